"""Shared set-up of the whole suite (docs/testing.md, "Organisation").

* Hermetic: the suite writes nothing into the checkout. Every cache (the trained toy policy, learned
  world models, JAX's compiled programs) lives in one folder per run, a fresh temporary folder unless
  ``PSMC_TEST_CACHE`` names one; ``PSMC_CACHE_DIR`` points the notebooks (and any subprocess) there.
* One JAX persistent compilation cache per run, shared by this process and its subprocesses
  (notebook kernels, the crash and sharding subprocesses, Ray workers) through the environment.
* One trained toy policy per run (``toy_policy``), trained on first use and shared by every test and
  notebook that needs it.
* Nothing skips but GPU tests: a skipped test (or module) that is not marked ``gpu`` fails the run.
* Hypothesis is derandomised (fixed seeds) and has no deadline (jit compiles).
"""
from __future__ import annotations

import fcntl
import os
import pathlib
import tempfile

# Before anything imports jax: the compilation cache is configured from the environment.
CACHE_ROOT = pathlib.Path(os.environ.get("PSMC_TEST_CACHE") or tempfile.mkdtemp(prefix="psmc-tests-"))
CACHE_ROOT.mkdir(parents=True, exist_ok=True)
os.environ["PSMC_TEST_CACHE"] = str(CACHE_ROOT)
os.environ["PSMC_CACHE_DIR"] = str(CACHE_ROOT)
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE_ROOT / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("psmc", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("psmc")

_UNEXPECTED_SKIPS: list[str] = []


@pytest.fixture(scope="session")
def cache_root() -> pathlib.Path:
    """This run's cache folder (outside the checkout)."""
    return CACHE_ROOT


@pytest.fixture(scope="session")
def policy_cache(cache_root) -> pathlib.Path:
    """The policy cache of this run (``--policy-cache`` of the bench commands the tests run)."""
    return cache_root / "policies"


@pytest.fixture(scope="session")
def toy_policy(policy_cache):
    """The BC-trained toy chunk policy (seed 0, the default config), trained once per run."""
    from policies.toy_policy import load_or_train_toy_policy

    policy_cache.mkdir(parents=True, exist_ok=True)
    with open(policy_cache / ".toy-policy.lock", "w") as lock:  # pytest-xdist workers: one trains, the others load
        fcntl.flock(lock, fcntl.LOCK_EX)
        return load_or_train_toy_policy(policy_cache, seed=0)


def _is_gpu(report) -> bool:
    return "gpu" in getattr(report, "keywords", {})


def pytest_runtest_logreport(report):
    if report.skipped and not hasattr(report, "wasxfail") and not _is_gpu(report):
        _UNEXPECTED_SKIPS.append(f"{report.nodeid}: {report.longrepr[-1] if isinstance(report.longrepr, tuple) else report.longrepr}")


def pytest_collectreport(report):
    if report.skipped:  # a whole module skipped (e.g. an importorskip of an extra that failed to install)
        _UNEXPECTED_SKIPS.append(f"{report.nodeid} (module): {report.longrepr}")


def pytest_terminal_summary(terminalreporter):
    if _UNEXPECTED_SKIPS:
        terminalreporter.section("skips outside the gpu marker (they fail the run)", red=True)
        for line in _UNEXPECTED_SKIPS:
            terminalreporter.line(line)


def pytest_sessionfinish(session, exitstatus):
    if _UNEXPECTED_SKIPS and exitstatus == 0:
        session.exitstatus = 1
