"""Each pytest-xdist worker runs on its own share of the CPUs the run started with (tests/conftest.py:
``worker_cpus``, applied when the worker starts, before JAX sizes its thread pools by the affinity)."""
import os
import subprocess
import sys

from tests.conftest import SUITE_CPUS, suite_process_cpus, worker_cpus


def test_the_shares_are_disjoint_non_empty_and_cover_the_cpus():
    for n in range(1, 18):
        cpus = tuple(range(3, 3 + n))  # any CPU numbers, not only 0..n-1
        for count in range(1, 7):
            shares = [worker_cpus(cpus, i, count) for i in range(count)]
            assert all(shares), (n, count, shares)
            if count <= n:
                assert set().union(*shares) == set(cpus) and sum(map(len, shares)) == n, (n, count, shares)
                assert max(map(len, shares)) - min(map(len, shares)) <= 1, (n, count, shares)
            else:  # more workers than CPUs: one CPU each, every CPU used
                assert all(len(s) == 1 for s in shares) and set().union(*shares) == set(cpus), (n, count, shares)


def test_this_process_and_its_subprocesses_run_on_the_workers_share():
    expected = suite_process_cpus()  # a run without xdist is not pinned: all of SUITE_CPUS
    assert os.sched_getaffinity(0) == expected, (os.environ.get("PYTEST_XDIST_WORKER"), SUITE_CPUS)
    child = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                           capture_output=True, text=True, check=True, timeout=60)
    assert child.stdout.strip() == str(sorted(expected))
