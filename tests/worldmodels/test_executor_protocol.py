"""Every simulator executor has the one interface, ``worldmodels.executors.SimulatorExecutor``: the same
methods with the same parameters (names, kinds, defaults), so a bridge can take any of them. Read from the
classes; nothing is started (the GPU executor cannot run here, its signatures can still be read)."""
from __future__ import annotations

import pytest

from worldmodels import executors
from worldmodels.maniskill.gpu import GpuExecutor
from worldmodels.maniskill.pool import ManiSkillLocalExecutor, ManiSkillWorkerPool
from worldmodels.maniskill.ray_actors import ManiSkillRayExecutor
from tests.helpers.protocols import mismatched_methods

PROTOCOL_METHODS = ("step", "refresh", "reset", "reset_many", "close")
EXECUTORS = (executors.LocalExecutor, executors.WorkerPool, executors.RayActorExecutor, ManiSkillLocalExecutor,
             ManiSkillWorkerPool, ManiSkillRayExecutor, GpuExecutor)


@pytest.mark.parametrize("cls", EXECUTORS, ids=lambda c: c.__name__)
def test_every_executor_has_the_protocol_methods_with_its_parameters(cls):
    assert not mismatched_methods(cls, executors.SimulatorExecutor, PROTOCOL_METHODS)
