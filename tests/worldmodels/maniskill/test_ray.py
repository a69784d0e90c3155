"""The ManiSkill Ray-actor executor (worldmodels.maniskill.ray_actors) against the real simulator at the
smallest scale: one actor on the run's local Ray cluster (tests/conftest.py::ray_cluster). Checked:
a few particle steps equal the in-process executor's bit for bit (with the settings' task hook, so
the actor imports the hook module). The executor's fault handling (a SIGKILLed actor restarted, an
actor's exception re-raised) is the shared class's, planted on Meta-World: tests/worldmodels/test_ray_executor.py."""
from __future__ import annotations

import pytest

from worldmodels.maniskill.settings import make_base_world
from tests.helpers.executor_batches import assert_remote_steps_equal_local

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]

N = 3


def make_world_on(backend):
    return make_base_world(backend=backend, **({"num_workers": 1} if backend == "ray" else {}))


def test_actor_steps_equal_the_local_executor(actor_worlds, actor_batch):
    assert_remote_steps_equal_local(*actor_worlds, actor_batch)
