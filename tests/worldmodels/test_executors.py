"""The shared simulator executors' fault handling (worldmodels.executors.WorkerPool), on a real
simulator: Meta-World's pick-place-v3 (MuJoCo) in two spawned worker processes. A crashed (SIGKILLed)
or hung (SIGSTOPped) worker is restarted and its slice retried, with the same answer bit for bit as
one process; failure past ``max_retries`` is a clear WorkerPoolError and the pool recovers on the next
call; an exception inside a worker is re-raised with its traceback. The ManiSkill bridge runs on the
same executor class (its own equality check: tests/worldmodels/maniskill/test_pool.py); a Meta-World
worker starts in ~3 s, a ManiSkill one in ~10 s, so the faults are planted here."""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time

import jax
import numpy as np
import pytest

from tests.helpers import start_faults
from tests.helpers.metaworld_sims import shared_world
from worldmodels.executors import WorkerPool, WorkerPoolError
from worldmodels.metaworld.world import bits_to_sim
from tests.helpers.executor_batches import leaves_equal

# one xdist worker for the Meta-World pool's users (this module, the exactness and planner tests): one pool per run
pytestmark = [pytest.mark.metaworld, pytest.mark.xdist_group("metaworld_pool")]

N = 6


@pytest.fixture(scope="module")
def worlds():
    """(one process, the run's shared pool of 2 workers: max_retries 2, a 120-s step timeout). Every test
    leaves the pool as it found it: a killed worker is restarted, changed timeouts are put back."""
    return shared_world("pick-place-v3"), shared_world("pick-place-v3", "pool", 2)




def _host(states):
    """The executor's own record of a batch of states (what the bridge's host callback sends)."""
    return {"sim": bits_to_sim(np.asarray(states.sim)), "script": np.asarray(states.script)}


def test_pool_gives_the_same_results_as_one_process(worlds, batch, reference):
    _, pool = worlds
    assert pool.executor.num_workers == 2 and len(set(pool.executor.pids)) == 2
    assert leaves_equal(jax.vmap(pool.step)(*batch), reference)
    for n in (3, 1):  # uneven and tiny batches are cut correctly too
        sub = jax.tree.map(lambda x: x[:n], batch)
        assert leaves_equal(jax.vmap(pool.step)(*sub), jax.tree.map(lambda x: x[:n], reference))


def test_crashed_worker_is_restarted_and_step_retried(worlds, batch, reference):
    _, pool = worlds
    ex = pool.executor
    before, victim = ex.restarts, ex.pids[0]
    os.kill(victim, signal.SIGKILL)
    with pytest.warns(RuntimeWarning, match="crashed"):
        got = jax.vmap(pool.step)(*batch)
    assert leaves_equal(got, reference)  # nothing dropped, nothing changed
    assert ex.restarts == before + 1 and victim not in ex.pids and len(ex.pids) == 2


def test_hung_worker_is_restarted_and_step_retried(worlds, batch, reference):
    _, pool = worlds
    ex = pool.executor
    before, victim = ex.restarts, ex.pids[1]
    saved = ex.step_timeout
    ex.step_timeout = 2.0  # a slice of 3 particles x 8 steps takes a few ms here
    os.kill(victim, signal.SIGSTOP)  # a real hang: the process is alive but answers nothing
    try:
        with pytest.warns(RuntimeWarning, match="hung"):
            got = jax.vmap(pool.step)(*batch)
    finally:
        ex.step_timeout = saved
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert leaves_equal(got, reference)
    assert ex.restarts == before + 1 and victim not in ex.pids


def test_repeated_failure_is_a_clear_error_and_the_pool_recovers(worlds, batch, reference):
    _, pool = worlds
    ex = pool.executor
    saved = ex.step_timeout, ex.max_retries
    victims = list(ex.pids)
    # Every worker really hangs and no retry is allowed, so the call fails after max_retries + 1 = 1
    # attempt. (A 1 ms timeout would be racy: a fast answer can arrive within the pool's 50 ms wait.)
    ex.step_timeout, ex.max_retries = 1.0, 0
    for pid in victims:
        os.kill(pid, signal.SIGSTOP)
    try:
        with pytest.raises(WorkerPoolError, match="failed 1 times.*hung"):
            ex.step(_host(batch[0]), np.asarray(batch[1]))
    finally:
        ex.step_timeout, ex.max_retries = saved
        for pid in victims:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    assert leaves_equal(jax.vmap(pool.step)(*batch), reference)  # the next call restarts what was killed


def test_exception_inside_a_worker_is_reraised_with_its_traceback(worlds, batch):
    _, pool = worlds
    bad = np.zeros((N, 8, 3), np.float32)  # wrong action dimension, past the JAX-side check
    with pytest.raises(WorkerPoolError, match=r"raised during 'step'(.|\n)*actions: expected shape"):
        pool.executor.step(_host(batch[0]), bad)


@pytest.mark.parametrize("factory,timeouts,match", [
    (start_faults.SlowToComeUp("pick-place-v3"), (1.0, 60.0), r"did not come up .* within alive_timeout=1.0s"),
    (start_faults.SlowToBuild("pick-place-v3"), (20.0, 1.0), r"did not build its simulator within start_timeout=1.0s"),
    (start_faults.DiesWhileBuilding("pick-place-v3"), (20.0, 20.0), r"died while starting \(exit code 3; .*crashed while building"),
], ids=["never-comes-up", "slow-build", "dies-building"])
def test_a_worker_that_does_not_start_fails_within_its_timeout_naming_the_phase(factory, timeouts, match):
    """A worker that never came up waited the whole start_timeout (300 s by default) with no word of the
    phase; now the interpreter has alive_timeout (30 s by default) to run, and the build start_timeout
    (the phase not under test gets a limit no healthy start reaches). Every worker of the failed pool is
    stopped (none is left running)."""
    alive_timeout, start_timeout = timeouts
    before = set(mp.active_children())  # the run's shared pool may be among them
    t0 = time.monotonic()
    with pytest.raises(WorkerPoolError, match=match):
        WorkerPool(factory, num_workers=2, alive_timeout=alive_timeout, start_timeout=start_timeout)
    assert time.monotonic() - t0 < 30
    deadline = time.monotonic() + 10  # killed processes are reaped asynchronously
    while time.monotonic() < deadline and set(mp.active_children()) - before:
        time.sleep(0.1)
    assert not set(mp.active_children()) - before
