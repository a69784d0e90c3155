"""Shared set-up of the whole suite (docs/testing.md, "Organisation").

* Hermetic: the suite writes nothing into the checkout. Every cache (the trained toy policy, learned
  world models, JAX's compiled programs) lives in one folder per run, a fresh temporary folder unless
  ``PSMC_TEST_CACHE`` names one (kept; the temporary one is removed at the end of the run); ``PSMC_CACHE_DIR``
  points the notebooks (and any subprocess) there.
* One JAX persistent compilation cache per run, shared by this process and its subprocesses
  (notebook kernels, the crash and sharding subprocesses, Ray workers) through the environment.
* Each pytest-xdist worker runs on its own share of the CPUs (``worker_cpus``), so that XLA:CPU, which sizes its
  thread pools by the CPU affinity, runs one pool per core instead of two pools on every core.
* One trained toy policy per run (``toy_policy``), trained on first use and shared by every test and
  notebook that needs it.
* Nothing skips but GPU tests: a skipped test (or module) that is not marked ``gpu`` fails the run.
* Nothing is written into the checkout: a file or folder that appears there during the run (other
  than ``__pycache__``) fails the run (``git status --ignored``, checked on the controller).
* Hypothesis is derandomised (fixed seeds) and has no deadline (jit compiles).
* An xdist worker ends its process after its exit handlers, without the interpreter's finalisation (which
  outlasted pytest-xdist's 10-s exit timeout at the end of every run).
"""
from __future__ import annotations

import atexit
import fcntl
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

# Before anything imports jax: the compilation cache is configured from the environment.
_CACHE_IS_TEMPORARY = not os.environ.get("PSMC_TEST_CACHE")  # made here (xdist workers inherit the variable): removed at the end
CACHE_ROOT = pathlib.Path(os.environ.get("PSMC_TEST_CACHE") or tempfile.mkdtemp(prefix="psmc-tests-"))
CACHE_ROOT.mkdir(parents=True, exist_ok=True)
os.environ["PSMC_TEST_CACHE"] = str(CACHE_ROOT)
os.environ["PSMC_CACHE_DIR"] = str(CACHE_ROOT)
os.environ["HYPOTHESIS_STORAGE_DIRECTORY"] = str(CACHE_ROOT / "hypothesis")  # else .hypothesis/ in the cwd
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE_ROOT / "jax"))
# every program, however quick to compile: the two workers, notebook kernels and subprocesses compile many of
# the same small ones (4 modules on 2 workers: 179 s against 185.5 s with a 0.5-s floor, mean of 2 runs each)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# XLA:CPU compiles faster without its fusion emitters and at backend optimisation level 1: the suite is mostly
# compilation (a toy psmc plan, N = 64, P = 10: 13.1-13.6 s -> 5.4-5.9 s under load, the same run time), and the
# plans make the same choices, their floats equal to float32 rounding (bit for bit on some CPUs, not on all:
# tests/suite/test_compiler_flags.py compares a plan with one compiled at XLA's defaults; docs/testing.md; the toy
# expert's demonstrations differ in their last bits, so the suite's toy policy is its own).
# Appended to XLA_FLAGS, so subprocesses inherit them; a flag already set there is kept.
FAST_COMPILE_XLA_FLAGS = ("--xla_cpu_use_fusion_emitters=false", "--xla_backend_optimization_level=1")
_xla_flags = os.environ.get("XLA_FLAGS", "").split()
_xla_flags += [f for f in FAST_COMPILE_XLA_FLAGS if not any(g.split("=")[0] == f.split("=")[0] for g in _xla_flags)]
os.environ["XLA_FLAGS"] = " ".join(_xla_flags)

# Each xdist worker on its own share of the CPUs the run started with (the controller records them; workers and their
# subprocesses inherit the variable and the affinity): -6% of the suite's time (docs/testing.md, "Budget").
SUITE_CPUS = tuple(int(c) for c in os.environ.setdefault(
    "PSMC_SUITE_CPUS", ",".join(map(str, sorted(os.sched_getaffinity(0))))).split(","))


def worker_cpus(cpus: tuple[int, ...], index: int, count: int) -> set[int]:
    """The CPUs of xdist worker ``index`` of ``count``: contiguous shares of ``cpus`` as equal as they divide
    (one CPU each, round robin, when there are more workers than CPUs)."""
    if count >= len(cpus):
        return {cpus[index % len(cpus)]}
    return set(cpus[index * len(cpus) // count: (index + 1) * len(cpus) // count])


def suite_process_cpus() -> set[int]:
    """The CPUs a process of the suite runs on: its xdist worker's share, or all of ``SUITE_CPUS`` without xdist."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if not worker:
        return set(SUITE_CPUS)
    return worker_cpus(SUITE_CPUS, int(worker[2:]), int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))


if os.environ.get("PYTEST_XDIST_WORKER"):
    os.sched_setaffinity(0, suite_process_cpus())

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("psmc", deadline=None, derandomize=True, print_blob=True, database=None)  # no .hypothesis/ in the checkout
settings.load_profile("psmc")

_UNEXPECTED_SKIPS: list[str] = []
_CHECKOUT = pathlib.Path(__file__).resolve().parents[1]
_BEFORE: set[str] | None = None
_IGNORED_IN_CHECKOUT = (".venv/", "__pycache__/", ".egg-info/")


def _untracked_paths() -> set[str] | None:
    """Untracked and ignored paths of the checkout (folders collapsed), or None outside a git checkout."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--ignored", "--untracked-files=normal"], cwd=_CHECKOUT,
                             capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    paths = {line[3:] for line in out.stdout.splitlines() if line[:2] in ("??", "!!")}
    return {p for p in paths if not any(part in p for part in _IGNORED_IN_CHECKOUT)}


def _is_controller(config) -> bool:
    return not hasattr(config, "workerinput")  # pytest-xdist workers have workerinput


def pytest_configure(config):
    global _BEFORE
    if _is_controller(config):
        _BEFORE = _untracked_paths()


@pytest.hookimpl(trylast=True)  # the last unconfigure hook: a worker may end its process here
def pytest_unconfigure(config):
    # JAX's exit handler frees every compiled program and cache (clear_backends, clear_caches): ~5 s in each xdist
    # worker after its ~2 000 compilations (measured, 2026-12-22), memory the process's exit returns anyway.
    jax_api = sys.modules.get("jax._src.api")
    if jax_api is not None:
        atexit.unregister(jax_api.clean_up)
    if _is_controller(config):
        if _CACHE_IS_TEMPORARY:  # ~50 MB a run (compiled programs, trained models)
            shutil.rmtree(CACHE_ROOT, ignore_errors=True)
    else:
        _end_worker_process()


def _end_worker_process() -> None:
    """An xdist worker, its results sent (``workerfinished`` goes out in its sessionfinish), ends here: the exit
    handlers run (the shared simulator pools' ``close``, multiprocessing's stop of daemonic children, Ray,
    logging), then the process ends without the interpreter's finalisation. That finalisation ran for more than
    10 s in the worker that ran the simulator tests, so the controller waited out pytest-xdist's 10-s exit
    timeout and killed it, at the end of every run (docs/testing.md). A child process still alive after the
    handlers (not daemonic): the normal exit, which waits for it."""
    import multiprocessing

    atexit._run_exitfuncs()
    if multiprocessing.active_children():
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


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


@pytest.fixture(scope="module")
def ray_cluster():
    """One local Ray cluster (2 CPUs) for the modules that use it, one after another (they share the
    ``SIMULATOR_GROUP`` xdist group below, so they run on one worker, consecutively): started by the first,
    shut down after the last test that uses it (``pytest_runtest_teardown`` below), since an idle cluster's nine
    processes cost ~4% of a core (2.2 s of CPU a minute, measured) for the rest of the run."""
    from worldmodels.ray_cluster import ensure_ray

    ray, _ = ensure_ray("local", num_cpus=2)  # the project's one way to start Ray; "local": new, whatever RAY_ADDRESS says
    yield ray


@pytest.fixture
def no_other_ray_cluster(monkeypatch, tmp_path):
    """This machine as Ray's "auto" lookup sees it, with no Ray cluster running (the suite's own may run: Ray
    would join it) and an empty RAY_TMPDIR; returns the path of the address file a `ray start` head writes there."""
    import ray._private.services as services

    monkeypatch.setattr(services, "find_gcs_addresses", frozenset)  # Ray greps the processes for running heads
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path))
    (tmp_path / "ray").mkdir()
    return tmp_path / "ray" / "ray_current_cluster"


def _uses_ray_cluster(item) -> bool:
    return "ray_cluster" in item.fixturenames


@pytest.hookimpl(trylast=True)  # after the item's own fixtures are torn down (actors closed first)
def pytest_runtest_teardown(item, nextitem):
    if _uses_ray_cluster(item) and (nextitem is None or not _uses_ray_cluster(nextitem)):
        import ray

        if ray.is_initialized():
            ray.shutdown()


# One xdist worker for every test on the run's Ray cluster or on ManiSkill: the cluster starts once, and only that
# worker imports ManiSkill (mani_skill.envs with SAPIEN: ~6.4 s per process, paid at collection by both workers
# while the modules called pytest.importorskip("mani_skill")). Its Ray modules come first and together (one cluster,
# shut down after the last), then the ManiSkill package (its package fixture, one fixed-schedule pool, built once).
SIMULATOR_GROUP = "ray_and_maniskill"

# The order of the run: the Ray and ManiSkill group first (one long unit of work), then the longest modules (measured:
# docs/testing.md), so that the two xdist workers finish together instead of one working through them alone at the
# end; the long ones that need no trained toy policy lead, so that the worker that does not train it (the first to
# need it does, ~45 s) has work meanwhile instead of waiting. An entry ending in "/" is a folder.
FIRST = ("bench/test_ray.py", "worldmodels/test_ray_executor.py", "worldmodels/maniskill/test_ray.py",
         "worldmodels/maniskill/test_determinism.py", "worldmodels/maniskill/test_pool.py", "worldmodels/maniskill/",
         "psmc/test_exact_agreement.py", "suite/test_compiler_flags.py", "bench/test_crash.py",
         "worldmodels/test_learned.py", "notebooks/test_notebooks.py", "worldmodels/test_clone_identity.py")


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the xdist_group marks
def pytest_collection_modifyitems(config, items):
    def rank(item):
        path = item.nodeid.split("::")[0]
        return next((i for i, first in enumerate(FIRST) if (f"/{first}" in f"/{path}" if first.endswith("/")
                                                           else path.endswith(first))), len(FIRST))

    for item in items:
        if item.get_closest_marker("maniskill") or _uses_ray_cluster(item):
            item.add_marker(pytest.mark.xdist_group(SIMULATOR_GROUP))
    items.sort(key=rank)  # stable: the order within a module and among the rest is kept


def _is_gpu(report) -> bool:
    return "gpu" in getattr(report, "keywords", {})


def pytest_runtest_logreport(report):
    if report.skipped and not hasattr(report, "wasxfail") and not _is_gpu(report):
        _UNEXPECTED_SKIPS.append(f"{report.nodeid}: {report.longrepr[-1] if isinstance(report.longrepr, tuple) else report.longrepr}")


def pytest_collectreport(report):
    if report.skipped:  # a whole module skipped (e.g. an importorskip of an extra that failed to install)
        _UNEXPECTED_SKIPS.append(f"{report.nodeid} (module): {report.longrepr}")


def _written_into_checkout() -> list[str]:
    after = _untracked_paths() if _BEFORE is not None else None
    return sorted(after - _BEFORE) if after is not None else []


def pytest_sessionfinish(session, exitstatus):
    if not _is_controller(session.config):
        return
    session.config._psmc_written = _written_into_checkout()
    if (_UNEXPECTED_SKIPS or session.config._psmc_written) and exitstatus in (0, 5):  # 5: all skipped, none ran
        session.exitstatus = 1


def pytest_terminal_summary(terminalreporter, config):
    if _UNEXPECTED_SKIPS:
        terminalreporter.section("skips outside the gpu marker (they fail the run)", red=True)
        for line in _UNEXPECTED_SKIPS:
            terminalreporter.line(line)
    written = getattr(config, "_psmc_written", [])
    if written:
        terminalreporter.section("written into the checkout by the suite (it fails the run)", red=True)
        for path in written:
            terminalreporter.line(path)
