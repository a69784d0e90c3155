"""The CPU worker pool against the real simulator: same results as one process; a crashed or hung
worker is restarted and its slice retried; repeated failure is a clear error; nothing is dropped."""
from __future__ import annotations

import os
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mani_skill")

from worldmodels.maniskill import make_world  # noqa: E402
from worldmodels.maniskill.pool import WorkerPoolError  # noqa: E402

pytestmark = [pytest.mark.xdist_group("maniskill_pool"), pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]

N = 6


@pytest.fixture(scope="module")
def worlds():
    local = make_world("PickCube-v1", backend="local")
    pool = make_world("PickCube-v1", backend="pool", num_workers=2, step_timeout=60.0, max_retries=2)
    yield local, pool
    pool.close()
    local.close()


@pytest.fixture(scope="module")
def batch(worlds):
    """N different particles (one chunk of different actions from one reset) and next actions."""
    local, _ = worlds
    s0 = local.reset(jax.random.key(7))
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (N,) + x.shape), s0)
    keys = jax.random.split(jax.random.key(0), N)
    first = jax.random.uniform(jax.random.key(1), (N, 8, 4), minval=-1, maxval=1)
    states, _ = jax.jit(jax.vmap(local.step))(states, first, keys)
    actions = jax.random.uniform(jax.random.key(2), (N, 8, 4), minval=-1, maxval=1)
    return states, actions, keys


def _equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope="module")
def reference(worlds, batch):
    local, _ = worlds
    return jax.jit(jax.vmap(local.step))(*batch)


def test_pool_gives_the_same_results_as_one_process(worlds, batch, reference):
    _, pool = worlds
    assert pool.executor.num_workers == 2 and len(set(pool.executor.pids)) == 2
    got = jax.jit(jax.vmap(pool.step))(*batch)
    assert _equal(got, reference)
    # uneven and tiny batches split correctly too (3 particles over 2 workers, 1 particle)
    for n in (3, 1):
        sub = jax.tree.map(lambda x: x[:n], batch)
        ref = jax.tree.map(lambda x: x[:n], reference)
        assert _equal(jax.vmap(pool.step)(*sub), ref)


def test_crashed_worker_is_restarted_and_step_retried(worlds, batch, reference):
    _, pool = worlds
    ex = pool.executor
    before, victim = ex.restarts, ex.pids[0]
    os.kill(victim, signal.SIGKILL)
    with pytest.warns(RuntimeWarning, match="crashed"):
        got = jax.jit(jax.vmap(pool.step))(*batch)
    assert _equal(got, reference)  # nothing dropped, nothing changed
    assert ex.restarts == before + 1 and victim not in ex.pids and len(ex.pids) == 2


def test_hung_worker_is_restarted_and_step_retried(worlds, batch, reference):
    _, pool = worlds
    ex = pool.executor
    before, victim = ex.restarts, ex.pids[1]
    saved = ex.step_timeout
    ex.step_timeout = 5.0  # a slice of 3 particles takes well under a second here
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
    assert _equal(got, reference)
    assert ex.restarts == before + 1 and victim not in ex.pids


def test_repeated_failure_is_a_clear_error_and_the_pool_recovers(worlds, batch, reference):
    _, pool = worlds
    ex = pool.executor
    saved = ex.step_timeout, ex.max_retries
    victims = list(ex.pids)
    # Every worker really hangs (alive, answering nothing) and no retry is allowed, so the call must
    # fail after max_retries + 1 = 1 attempt. (A 1 ms timeout was racy: a fast worker's answer could
    # arrive within the pool's 50 ms wait and be accepted.)
    ex.step_timeout, ex.max_retries = 1.0, 0
    for pid in victims:
        os.kill(pid, signal.SIGSTOP)
    try:
        with pytest.raises(WorkerPoolError, match="failed 1 times.*hung"):
            ex.step({k: np.asarray(getattr(batch[0], k)) for k in batch[0]._fields},
                    np.asarray(batch[1]))
    finally:
        ex.step_timeout, ex.max_retries = saved
        for pid in victims:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    # the next call restarts what was killed and works again
    assert _equal(jax.vmap(pool.step)(*batch), reference)


def test_exception_inside_a_worker_is_reraised_with_its_traceback(worlds, batch):
    _, pool = worlds
    rec = {k: np.asarray(getattr(batch[0], k)) for k in batch[0]._fields}
    bad = np.zeros((N, 8, 3), np.float32)  # wrong action dimension, bypassing the JAX-side check
    with pytest.raises(WorkerPoolError, match="raised during 'step'"):
        pool.executor.step(rec, bad)
