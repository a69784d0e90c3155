"""Every simulator executor has the one interface, ``worldmodels.executors.SimulatorExecutor``: the same
methods with the same parameters (names, kinds, defaults), so a bridge can take any of them. Read from the
classes; nothing is started (the GPU executor cannot run here, its signatures can still be read)."""
from __future__ import annotations

import inspect

import pytest

from worldmodels import executors
from worldmodels.maniskill.gpu import GpuExecutor
from worldmodels.maniskill.pool import ManiSkillLocalExecutor, ManiSkillWorkerPool
from worldmodels.maniskill.ray_actors import ManiSkillRayExecutor

PROTOCOL_METHODS = ("step", "refresh", "reset", "reset_many", "close")
EXECUTORS = (executors.LocalExecutor, executors.WorkerPool, executors.RayActorExecutor, ManiSkillLocalExecutor,
             ManiSkillWorkerPool, ManiSkillRayExecutor, GpuExecutor)


def _parameters(fn) -> list[tuple]:
    # Ray adds a keyword-only ``_ray_trace_ctx=None`` to the methods of a class it has made an actor of
    # (RayActorExecutor's actors are LocalExecutors), in this process once a Ray test ran here: not ours
    return [(p.name, p.kind, p.default) for p in inspect.signature(fn).parameters.values()
            if p.name != "_ray_trace_ctx"]


@pytest.mark.parametrize("cls", EXECUTORS, ids=lambda c: c.__name__)
def test_every_executor_has_the_protocol_methods_with_its_parameters(cls):
    for name in PROTOCOL_METHODS:
        assert _parameters(getattr(cls, name)) == _parameters(getattr(executors.SimulatorExecutor, name)), \
            f"{cls.__name__}.{name}"
