"""The shared Ray-actor executor (worldmodels.executors.RayActorExecutor) on a real simulator:
Meta-World's pick-place-v3 in one actor on the run's local Ray cluster (tests/conftest.py::ray_cluster).
Checked: the actor's steps equal one process's bit for bit (also from its own output states, the
restore path); a SIGKILLed actor is restarted by Ray and the call gives the same answer; an exception
inside the actor is a WorkerPoolError with its traceback. (The ManiSkill bridge on the same executor:
tests/worldmodels/maniskill/test_ray.py.)"""
from __future__ import annotations

import os
import signal

import jax
import numpy as np
import pytest

from worldmodels.executors import WorkerPoolError
from worldmodels.metaworld import make_world
from worldmodels.metaworld.world import bits_to_sim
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


def test_exception_inside_the_actor_is_reraised(actor_worlds, actor_batch):
    _, remote = actor_worlds
    rec = {"sim": bits_to_sim(np.asarray(actor_batch[0].sim)), "script": np.asarray(actor_batch[0].script)}
    bad = np.zeros((N, remote.chunk_len, 3), np.float32)  # wrong action dimension, past the JAX-side check
    with pytest.raises(WorkerPoolError, match="raised during 'step'"):
        remote.executor.step(rec, bad)
