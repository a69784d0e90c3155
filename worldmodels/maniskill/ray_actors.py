"""A ManiSkill executor whose simulators are Ray actors (one physx_cpu env per actor), for simulators
on other machines; the same interface as :mod:`worldmodels.maniskill.pool` (``layout``,
``step(batch, actions, edit)``, ``refresh(batch)``, ``reset(seed)``, ``reset_many(seeds)``, ``close()``).
The executor is the shared :class:`worldmodels.executors.RayActorExecutor` over
:class:`worldmodels.maniskill.pool.ManiSkillSims`.

``make_world(backend="ray", num_workers=A)`` builds A actors. ``ray.init()`` starts a local cluster
unless Ray is already initialised in this process or ``address`` is given (``address="auto"`` or
``"HOST:6379"`` joins an existing cluster; Ray also honours the ``RAY_ADDRESS`` environment variable),
so the actors can live on the machines of a cluster while the planner (JAX) runs here.

A batch of N particles is cut into contiguous slices (``slices_per_actor`` per actor) that idle
actors take in turn (``ray.util.ActorPool``, answers in slice order), so results are identical to the
local executor's: restores are bit-exact on CPU, whichever env steps a particle.

Faults: an actor whose process dies is restarted by Ray (``max_restarts=max_retries``: a fresh env)
and the slice it was running is sent again (``max_task_retries``): every call is a pure function of
its inputs (the state is restored from the batch), so a retried slice gives the same answer. A
Python exception inside an actor (a deterministic error, e.g. bad input) is not retried: it is
re-raised as :class:`worldmodels.maniskill.pool.WorkerPoolError` with the actor's traceback, as is
an actor that died more than ``max_retries`` times. No particle is ever silently dropped.
"""
from __future__ import annotations

from worldmodels import executors
from worldmodels.maniskill.env import EnvSpec
from worldmodels.maniskill.pool import ManiSkillSims, WorkerPoolError  # noqa: F401  (re-exported)


class ManiSkillRayExecutor(executors.RayActorExecutor):
    """physx_cpu simulators as Ray actors (see the module doc and :class:`worldmodels.executors.RayActorExecutor`).

    Args: spec (the env every actor builds), num_actors, address, max_retries, slices_per_actor,
    actor_options, start_timeout, step_timeout as there; hook_modules: modules each actor imports first.
    """

    def __init__(self, spec: EnvSpec, num_actors: int = 1, *, address: str | None = None, max_retries: int = 2,
                 hook_modules: tuple = (), slices_per_actor: int = 1, actor_options: dict | None = None,
                 start_timeout: float = 300.0, step_timeout: float = 120.0):
        self.spec = spec
        self.hook_modules = tuple(hook_modules)
        super().__init__(ManiSkillSims(spec, self.hook_modules), num_actors, address=address,
                         max_retries=max_retries, slices_per_actor=slices_per_actor,
                         actor_options=actor_options, start_timeout=start_timeout,
                         step_timeout=step_timeout)
