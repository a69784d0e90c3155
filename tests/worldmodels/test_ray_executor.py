"""The shared Ray-actor executor (worldmodels.executors.RayActorExecutor) on a real simulator:
Meta-World's pick-place-v3 in one actor on the run's local Ray cluster (tests/conftest.py::ray_cluster).
Checked: the actor's steps equal one process's bit for bit (also from its own output states, the
restore path); a SIGKILLed actor is restarted by Ray and the call gives the same answer; an exception
inside the actor is a WorkerPoolError with its traceback. (The ManiSkill bridge on the same executor:
tests/worldmodels/maniskill/test_ray.py.)"""
from __future__ import annotations

import contextlib
import os
import signal
import time

import jax
import numpy as np
import pytest

from worldmodels.executors import RayActorExecutor, WorkerPoolError
from worldmodels.metaworld import make_world
from worldmodels.metaworld.sim import MetaWorldSims
from worldmodels.metaworld.world import bits_to_sim
from worldmodels.ray_cluster import ClusterTooSmallError
from tests.helpers.executor_batches import assert_remote_steps_equal_local, leaves_equal

pytestmark = pytest.mark.metaworld

N = 3


def make_world_on(backend):
    options = {"num_workers": 1, "max_retries": 1} if backend == "ray" else {}
    return make_world("pick-place-v3", "training", backend=backend, **options)


def test_actor_steps_equal_the_local_executor(actor_worlds, actor_batch):
    assert_remote_steps_equal_local(*actor_worlds, actor_batch)


def test_killed_actor_is_restarted_and_the_call_gives_the_same_answer(actor_worlds, actor_batch):
    local, remote = actor_worlds
    (victim,) = remote.executor.pids
    os.kill(victim, signal.SIGKILL)
    got = jax.vmap(remote.step)(*actor_batch)
    assert leaves_equal(got, jax.vmap(local.step)(*actor_batch))
    assert remote.executor.pids != [victim]


def _host_record(states):
    """The executor's own record of a batch of states (what the bridge's host callback sends)."""
    return {"sim": bits_to_sim(np.asarray(states.sim)), "script": np.asarray(states.script)}


def test_hung_actor_fails_the_call_within_step_timeout_and_is_replaced(actor_worlds, actor_batch):
    """A SIGSTOPped actor never answers: ray.get waited for ever. Past step_timeout the call raises
    WorkerPoolError naming it, the actor is replaced by a new one (a new process; Ray's restart budget,
    max_retries = 1 here, is spent by the kill test) and the next call answers as before."""
    local, remote = actor_worlds
    executor = remote.executor
    (victim,) = executor.pids
    saved, executor.step_timeout = executor.step_timeout, 2.0
    try:
        os.kill(victim, signal.SIGSTOP)
        t0 = time.monotonic()
        with pytest.raises(WorkerPoolError, match=r"to 'step' within step_timeout=2.0s \(hung\); every actor was replaced by a new one"):
            executor.step(_host_record(actor_batch[0]), np.asarray(actor_batch[1]))
        assert time.monotonic() - t0 < 30
    finally:
        executor.step_timeout = saved
        with contextlib.suppress(ProcessLookupError):  # killed by Ray: gone already
            os.kill(victim, signal.SIGCONT)
    assert leaves_equal(jax.vmap(remote.step)(*actor_batch), jax.vmap(local.step)(*actor_batch))
    assert executor.pids != [victim]


def test_exception_inside_the_actor_is_reraised(actor_worlds, actor_batch):
    _, remote = actor_worlds
    rec = _host_record(actor_batch[0])
    bad = np.zeros((N, remote.chunk_len, 3), np.float32)  # wrong action dimension, past the JAX-side check
    with pytest.raises(WorkerPoolError, match="raised during 'step'"):
        remote.executor.step(rec, bad)


def _cpus_free_again(ray, before: float, timeout_s=20.0):
    """True once the cluster has ``before`` CPUs available again (killed actors release theirs
    asynchronously; the module's own actor, if any, holds one throughout)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ray.available_resources().get("CPU", 0) == before:
            return True
        time.sleep(0.2)
    return False


def test_actors_the_cluster_cannot_hold_or_that_do_not_start_in_time_fail_at_once_naming_why(ray_cluster):
    """More actors than the cluster's CPUs (or a resource it lacks) used to wait for ever in ray.get; an
    actor slower than start_timeout too. They raise ClusterTooSmallError naming what is short and
    WorkerPoolError naming start_timeout, within seconds,
    and leave nothing holding the cluster's CPUs (the CPUs free before are free again; the run's cluster,
    which these calls did not start, stays up)."""
    ray = ray_cluster
    free = ray.available_resources().get("CPU", 0)
    cpus = int(ray.cluster_resources()["CPU"])
    factory = MetaWorldSims("pick-place-v3")
    t0 = time.monotonic()
    with pytest.raises(ClusterTooSmallError,
                       match=f"cannot hold {cpus + 1} Meta-World actors: {cpus + 1} x 1 CPU > the cluster's {cpus}"):
        RayActorExecutor(factory, cpus + 1)
    with pytest.raises(ClusterTooSmallError, match="1 x 1 simulator_host > the cluster's 0"):
        RayActorExecutor(factory, 1, actor_options={"resources": {"simulator_host": 1}})
    assert time.monotonic() - t0 < 30  # no actor was even created
    with pytest.raises(WorkerPoolError, match="did not start within start_timeout=0.05s"):
        RayActorExecutor(factory, 1, start_timeout=0.05)  # a Ray actor's process alone takes longer
    assert ray.is_initialized() and _cpus_free_again(ray, free)
