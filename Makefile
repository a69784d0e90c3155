# Every target does its own set-up from a fresh clone: a virtual environment in .venv,
# the CPU build of torch pinned to 2.13.0 (an unpinned torch pulls a multi-GB CUDA build),
# then the project with the extras its tests and benchmarks use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: test bench perf mutate clean

# Python writes the bytecode of the modules it imports (into .venv and ignored __pycache__ folders): this machine's
# environment sets PYTHONDONTWRITEBYTECODE=1, and uv installs no bytecode, so every process of the suite (two
# workers, notebook kernels, subprocesses, pool workers, Ray's processes) compiled jax, numpy, torch, ... from
# source again (import jax, scipy, matplotlib: 5.3 s against 2.4 s once written; the whole suite: no gain beyond
# this machine's noise, docs/testing.md).
unexport PYTHONDONTWRITEBYTECODE

# The install runs through uv (from PyPI; ~10 s here against ~75 s for pip, the same versions). uv does not
# read pip's configuration: pip's local wheel folders (where this machine keeps the CPU torch wheel) are
# passed on from PIP_FIND_LINKS and from pip's config files.
EXTRAS := dev,bench,perf,maniskill,torch,ray,metaworld
FIND_LINKS = $(foreach d,$(sort $(PIP_FIND_LINKS) $(shell $(PYTHON) -m pip config get global.find-links 2>/dev/null)),--find-links $(d))

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q uv
	$(VENV)/bin/uv pip install -q --python $(PY) $(FIND_LINKS) torch==2.13.0 -e ".[$(EXTRAS)]"
	touch $(STAMP)

# Two pytest-xdist workers (one per core here; tests sharing a module fixture keep one worker), one
# trained toy policy and one JAX compilation cache per run, outside the checkout (tests/conftest.py;
# PSMC_TEST_CACHE=DIR keeps them in DIR across runs). Nothing skips but `gpu` tests.
PYTEST_WORKERS ?= 2

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider -n $(PYTEST_WORKERS) --dist loadgroup

bench: $(STAMP)
	$(PY) -m bench toy --profile quick --out results/toy-quick --resume

perf: $(STAMP)
	$(PY) -m bench perf --out results/perf

# mutation testing of psmc/ (docs/testing.md): every planted bug must be caught; not part of `make test`
mutate: $(STAMP)
	$(PY) tools/mutate.py --out results/mutate.json

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
