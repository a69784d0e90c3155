"""Fixtures of the Ray-actor executor tests (test_ray_executor.py: Meta-World; maniskill/test_ray.py: ManiSkill).
A module using them defines ``N`` (particles) and ``make_world_on(backend)``: its simulator's world with
``backend="local"`` or with ``backend="ray"`` on one actor."""
import pytest

from tests.helpers.executor_batches import reset_batch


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
