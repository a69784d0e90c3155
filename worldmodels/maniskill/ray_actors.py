"""A ManiSkill executor whose simulators are Ray actors (one physx_cpu env per actor), for simulators
on other machines; the same interface as :mod:`worldmodels.maniskill.pool` (``layout``,
``step(batch, actions, edit)``, ``refresh(batch)``, ``reset(seed)``, ``reset_many(seeds)``, ``close()``).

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

import os
import socket

import numpy as np

from worldmodels.maniskill.env import (EnvSpec, SimEnv, concat_records, refresh_records, reset_records, row_slices,
                                       slice_edit, slice_rows, step_records)
from worldmodels.maniskill.pool import WorkerPoolError


class SimActor:
    """The body of one Ray actor: one physx_cpu env (``SimEnv``, num_envs=1) and the pool's ops."""

    def __init__(self, spec: EnvSpec, seed: int, hook_modules: tuple = ()):
        import importlib

        import torch

        torch.set_num_threads(1)  # one core per actor; the actors are the parallelism
        for name in hook_modules:  # modules that register the spec's task hook in this process
            importlib.import_module(name)
        self.sim = SimEnv(spec, num_envs=1, seed=seed)

    def info(self) -> tuple:
        return socket.gethostname(), os.getpid(), self.sim.layout

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        return step_records(self.sim, batch, actions, edit)

    def refresh(self, batch: dict) -> dict:
        return refresh_records(self.sim, batch)

    def reset(self, seed: int) -> dict:
        return self.sim.reset(seed)

    def reset_many(self, seeds: list) -> dict:
        return reset_records(self.sim, seeds)


class RayActorExecutor:
    """physx_cpu simulators as Ray actors (see the module doc).

    Args:
      spec: the env every actor builds.
      num_actors: A >= 1.
      address: a Ray cluster to join (None: the one this process has, else a new local one).
      max_retries: restarts of an actor (and re-sends of the slice it was running) before an error.
      hook_modules: modules each actor imports first (ones that register the spec's TaskHook).
      slices_per_actor: a batch is cut into up to A * slices_per_actor contiguous slices.
      actor_options: extra ``ray.remote`` options for the actors (e.g. ``{"resources": {...}}`` to
        place them on simulator machines).
    """

    def __init__(self, spec: EnvSpec, num_actors: int = 1, *, address: str | None = None, max_retries: int = 2,
                 hook_modules: tuple = (), slices_per_actor: int = 1, actor_options: dict | None = None):
        try:
            import ray
        except ImportError as err:
            raise RuntimeError("backend 'ray' needs the ray package: pip install -e '.[ray]'") from err
        for name, value, low in (("num_actors", num_actors, 1), ("max_retries", max_retries, 0),
                                 ("slices_per_actor", slices_per_actor, 1)):
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": False}
            ray.init(address=address, **kwargs) if address is not None else ray.init(**kwargs)
            self._started = address is None
        self.spec = spec
        self.num_workers = int(num_actors)
        self.max_retries = int(max_retries)
        self.slices_per_actor = int(slices_per_actor)
        options = {"num_cpus": 1, "max_restarts": self.max_retries, "max_task_retries": self.max_retries,
                   **(actor_options or {})}
        cls = ray.remote(**options)(SimActor)
        self._actors = [cls.remote(spec, i, tuple(hook_modules)) for i in range(self.num_workers)]
        infos = self._get([a.info.remote() for a in self._actors], "start")
        self.layout = infos[0][2]
        self.hosts = [f"{h}:{p}" for h, p, _ in infos]

    @property
    def pids(self) -> list[int]:
        """Process ids of the actors now (a restarted actor has a new one)."""
        return [p for _, p, _ in self._get([a.info.remote() for a in self._actors], "info")]

    def _get(self, refs, op: str):
        return self._guarded(op, lambda: self._ray.get(refs))

    def _guarded(self, op: str, fn):
        ray = self._ray
        try:
            return fn()
        except ray.exceptions.RayTaskError as err:  # the actor's own code raised: not retried
            raise WorkerPoolError(f"a ManiSkill Ray actor raised during {op!r}:\n{err}") from None
        except ray.exceptions.RayActorError as err:
            raise WorkerPoolError(f"a ManiSkill Ray actor died during {op!r} more than max_retries="
                                  f"{self.max_retries} times: {err}. No result was dropped: the whole call "
                                  "failed.") from None

    def _run(self, op: str, payloads: list) -> list:
        """Every payload (a slice) on some actor; answers in payload order (dynamic: idle actors take
        the next slice)."""
        from ray.util import ActorPool

        if len(payloads) <= len(self._actors):  # one slice each
            return self._get([getattr(a, op).remote(*p) for a, p in zip(self._actors, payloads)], op)
        pool = ActorPool(self._actors)
        return self._guarded(op, lambda: list(pool.map(lambda a, p: getattr(a, op).remote(*p), payloads)))

    def _split(self, n: int) -> list[slice]:
        return row_slices(n, self.num_workers * self.slices_per_actor)

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        """Step N particles split over the actors; results in particle order."""
        slices = self._split(actions.shape[0])
        return concat_records(self._run("step", [(slice_rows(batch, s), actions[s], slice_edit(edit, s))
                                                 for s in slices]))

    def refresh(self, batch: dict) -> dict:
        return concat_records(self._run("refresh", [(slice_rows(batch, s),)
                                                    for s in self._split(batch["physics"].shape[0])]))

    def reset(self, seed: int) -> dict:
        return self._run("reset", [(int(seed),)])[0]

    def reset_many(self, seeds) -> dict:
        seeds = [int(x) for x in np.asarray(seeds).reshape(-1)]
        return concat_records(self._run("reset_many", [(seeds[s],) for s in self._split(len(seeds))]))

    def close(self) -> None:
        for a in self._actors:
            try:
                self._ray.kill(a, no_restart=True)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._actors = []
        if self._started:
            self._ray.shutdown()
            self._started = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
