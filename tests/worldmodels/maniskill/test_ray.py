"""The ManiSkill Ray-actor executor (worldmodels.maniskill.ray_actors) against the real simulator at the
smallest scale: one actor on the run's local Ray cluster (tests/conftest.py::ray_cluster). Checked:
a few particle steps equal the in-process executor's bit for bit (with the settings' task hook, so
the actor imports the hook module). The executor's fault handling (a SIGKILLed actor restarted, an
actor's exception re-raised) is the shared class's, planted on Meta-World: tests/worldmodels/test_ray_executor.py."""
from __future__ import annotations

import pytest

from worldmodels.maniskill.settings import make_base_world
from tests.helpers.executor_batches import assert_remote_steps_equal_local, reset_batch

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]

N = 3


@pytest.fixture(scope="module")
def worlds(ray_cluster):
    local = make_base_world(backend="local")
    remote = make_base_world(backend="ray", num_workers=1)
    yield local, remote
    remote.close()
    local.close()


@pytest.fixture(scope="module")
def batch(worlds):
    local, _ = worlds
    return reset_batch(local, N)


def test_actor_steps_equal_the_local_executor(worlds, batch):
    assert_remote_steps_equal_local(*worlds, batch)
