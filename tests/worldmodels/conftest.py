"""Fixtures of the executor tests of both simulators.

- ``batch`` / ``reference`` (the pool tests: test_executors.py for Meta-World, maniskill/test_pool.py for
  ManiSkill): the module defines ``N`` (particles) and a ``worlds`` fixture (local world, world on the pool).
- ``actor_worlds`` / ``actor_batch`` (the Ray-actor tests: test_ray_executor.py, maniskill/test_ray.py): the
  module defines ``N`` and ``make_world_on(backend)``, its simulator's world with ``backend="local"`` or with
  ``backend="ray"`` on one actor.
"""
import jax
import pytest

from tests.helpers.executor_batches import diverse_batch, reset_batch


@pytest.fixture(scope="module")
def batch(request, worlds):
    """``N`` different particles (one chunk of different actions from one reset) and their next actions."""
    return diverse_batch(worlds[0], request.module.N)


@pytest.fixture(scope="module")
def reference(worlds, batch):
    """The local world's step of ``batch`` (vmapped): what every executor must give."""
    return jax.vmap(worlds[0].step)(*batch)


@pytest.fixture(scope="module")
def actor_worlds(request, ray_cluster):
    """(the module's world in this process, the same world on one Ray actor of the run's cluster)."""
    local, remote = request.module.make_world_on("local"), request.module.make_world_on("ray")
    yield local, remote
    remote.close()
    local.close()


@pytest.fixture(scope="module")
def actor_batch(request, actor_worlds):
    """``reset_batch`` of ``N`` particles from the local world."""
    return reset_batch(actor_worlds[0], request.module.N)
