"""Executors that step a batch of particles on ManiSkill's CPU backend (physx_cpu, num_envs=1).

The executors themselves are the shared ones of :mod:`worldmodels.executors` (one interface for the
ManiSkill and Meta-World bridges); this module supplies what they simulate, :class:`ManiSkillSims`
(a picklable factory of :class:`ManiSkillOps`: one ``SimEnv`` and the record ops of
:mod:`worldmodels.maniskill.env`), and keeps the ManiSkill constructors:

* :class:`ManiSkillLocalExecutor`: one env in this process; particles stepped one after another.
* :class:`ManiSkillWorkerPool`: W worker processes (multiprocessing, ``spawn``), each with its own env. A batch
  of N particles is cut into contiguous slices (up to 4 per worker) that idle workers take in turn,
  and the answers are concatenated back in order, so results are identical to :class:`ManiSkillLocalExecutor`
  (restores are bit-exact on CPU away from contact; docs/maniskill.md, "Determinism").

Fault handling (crash / hang / exception inside a worker) is the shared pool's:
:mod:`worldmodels.executors`. All executors share one interface: ``layout``, ``step(batch, actions)``,
``refresh(batch)``, ``reset(seed)``, ``close()`` over the boundary records of :mod:`worldmodels.maniskill.env`.
"""
from __future__ import annotations

import dataclasses
import importlib

from worldmodels import executors
from worldmodels.executors import WorkerPoolError  # noqa: F401  (re-exported: the pool's error)
from worldmodels.maniskill.env import EnvSpec, SimEnv, refresh_records, reset_records, step_records


class ManiSkillOps:
    """The executor ops over one ``SimEnv`` (num_envs=1)."""

    def __init__(self, sim: SimEnv):
        self.sim = sim
        self.layout = sim.layout

    def step(self, batch, actions, edit=None):
        return step_records(self.sim, batch, actions, edit)

    def refresh(self, batch):
        return refresh_records(self.sim, batch)

    def reset(self, seed):
        return self.sim.reset(seed)

    def reset_many(self, seeds):
        return reset_records(self.sim, seeds)

    def close(self):
        self.sim.close()


@dataclasses.dataclass(frozen=True)
class ManiSkillSims:
    """Factory of ManiSkill simulators for :mod:`worldmodels.executors` (picklable: spawned workers
    and Ray actors build their own). ``hook_modules``: modules each worker imports first (ones that
    register the spec's TaskHook)."""

    spec: EnvSpec
    hook_modules: tuple = ()
    name: str = "ManiSkill"

    def setup_worker(self) -> None:
        import torch

        torch.set_num_threads(1)  # one core per worker; the pool is the parallelism
        for module in self.hook_modules:
            importlib.import_module(module)

    def build(self, seed: int) -> ManiSkillOps:
        return ManiSkillOps(SimEnv(self.spec, num_envs=1, seed=seed))


class ManiSkillLocalExecutor(executors.LocalExecutor):
    """One physx_cpu env in the calling process (the single-process reference); ``sim`` is its SimEnv."""

    def __init__(self, spec: EnvSpec, seed: int = 0):
        super().__init__(ManiSkillSims(spec), seed=seed)
        self.spec = spec
        self.sim = self.ops.sim


class ManiSkillWorkerPool(executors.WorkerPool):
    """W spawned worker processes, one physx_cpu env each (:class:`worldmodels.executors.WorkerPool`).

    Args: spec (the env every worker builds), num_workers, step_timeout, start_timeout, max_retries,
    slices_per_worker, alive_timeout as there; hook_modules: modules each worker imports first (e.g.
    ones that register TaskHooks).
    """

    def __init__(self, spec: EnvSpec, num_workers: int | None = None, step_timeout: float = 120.0,
                 start_timeout: float = 300.0, max_retries: int = 2, hook_modules: tuple = (),
                 slices_per_worker: int = 4, alive_timeout: float = 30.0):
        self.spec = spec
        self.hook_modules = tuple(hook_modules)
        super().__init__(ManiSkillSims(spec, self.hook_modules), num_workers=num_workers,
                         step_timeout=step_timeout, start_timeout=start_timeout, max_retries=max_retries,
                         slices_per_worker=slices_per_worker, alive_timeout=alive_timeout)
