"""ManiSkill3 as a world model for the jitted planner: ``ManiSkillWorld``.

A particle is a :class:`ManiSkillState`, a JAX pytree holding everything a restore needs (flat physics
state, controller state for ``*_target_*`` control modes, elapsed step count, task state outside
physics) plus the boundary observation. ``world.step(state, actions[K, d_act], key)`` restores the
particle in a real ManiSkill env, executes the K low-level actions and returns the next boundary state
and ``info = {"success": bool[K], "reward": float32[K], "log_prob": float32[]}``.

The simulator runs on the host through ``jax.pure_callback(..., vmap_method="expand_dims")``: under
``jax.vmap`` over N particles (as ``psmc.power_smc`` calls it) the callback receives the whole batch,
so one chunk of N particles is ONE host call, which the executor spreads over its worker processes
(:class:`worldmodels.maniskill.pool.ManiSkillWorkerPool`) or the rows of one GPU env
(:class:`worldmodels.maniskill.gpu.GpuExecutor`).

Randomness: ManiSkill physics is deterministic. With ``action_noise > 0`` the world perturbs each
low-level action by Gaussian noise xi ~ N(0, action_noise^2) drawn from ``key`` (fresh randomness per
particle and chunk) and reports ``info["log_prob"] = log N(xi; 0, action_noise^2 I)`` summed over the
chunk, so ``target="full"`` works; with ``action_noise == 0`` (default) ``log_prob`` is 0 and imagined
rollouts equal reality from the same state.

The world object is a pytree whose only leaf is ``action_noise``; the executor is static (referenced by
an integer handle), so changing the noise does not recompile and two worlds on one executor share code.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psmc.keys import check_key
from worldmodels.executors import (OnRegisteredExecutor, check_build_seed, check_pool_kwargs, flatten_batch,
                                   register_executor, registered)
from worldmodels.executors import release_executor  # noqa: F401  (re-exported: worldmodels.maniskill's API)
from worldmodels.maniskill.env import BOUNDARY_FIELDS, EnvSpec, StateLayout


class ManiSkillState(NamedTuple):
    """One particle at a replanning boundary (leading batch axes allowed on every leaf).

    physics float32[D_phys], controller float32[D_ctrl], elapsed int32[], task float32[D_task],
    obs float32[D_obs] (the observation ``observe`` returns; a cache of the restored state's obs).
    """

    physics: jax.Array
    controller: jax.Array
    elapsed: jax.Array
    task: jax.Array
    obs: jax.Array


def _host_step(handle, physics, controller, elapsed, task, actions, *edit):
    """pure_callback target: all (vmapped) particles of one chunk in one call.

    edit (optional): (start, stop) static ints bound by partial, then at int32[], values float32[E].
    """
    executor = registered(handle)
    if edit:
        start, stop, at, values = edit
        arrays, ranks = (physics, controller, elapsed, task, actions, at, values), (1, 1, 0, 1, 2, 0, 1)
    else:
        arrays, ranks = (physics, controller, elapsed, task, actions), (1, 1, 0, 1, 2)
    bshape, flat = flatten_batch(arrays, ranks)
    p, c, e, t, a = flat[:5]
    ed = None if not edit else {"at": flat[5], "start": start, "stop": stop, "values": flat[6]}
    out = executor.step(dict(physics=p, controller=c, elapsed=e, task=t), np.asarray(a, np.float32),
                        *(() if ed is None else (ed,)))
    return tuple(out[k].reshape(bshape + out[k].shape[1:]) for k in BOUNDARY_FIELDS + ("success", "reward"))


def _host_step_edit(handle, start, stop, physics, controller, elapsed, task, actions, at, values):
    return _host_step(handle, physics, controller, elapsed, task, actions, start, stop, at, values)


def _host_reset(handle, seeds):
    executor = registered(handle)
    seeds = np.asarray(seeds)
    out = executor.reset_many(seeds.reshape(-1))
    return tuple(out[k].reshape(seeds.shape + out[k].shape[1:]) for k in BOUNDARY_FIELDS)


def _host_refresh(handle, physics, controller, elapsed, task):
    executor = registered(handle)
    bshape, (p, c, e, t) = flatten_batch((physics, controller, elapsed, task), (1, 1, 0, 1))
    out = executor.refresh(dict(physics=p, controller=c, elapsed=e, task=t))
    return tuple(out[k].reshape(bshape + out[k].shape[1:]) for k in BOUNDARY_FIELDS)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["action_noise"],
                   meta_fields=["handle", "layout", "chunk_len"])
@dataclasses.dataclass(frozen=True)
class ManiSkillWorld(OnRegisteredExecutor):
    """WorldModel over a ManiSkill3 task (see module doc). Build with :func:`make_world`.

    handle: executor handle (static); layout: :class:`StateLayout` (static); chunk_len: K (static);
    action_noise: float32[] std of the per-step Gaussian action noise (traced).
    """

    handle: int
    layout: StateLayout
    chunk_len: int
    action_noise: Any = 0.0

    # ---- WorldModel protocol -------------------------------------------------------------
    def observe(self, state: ManiSkillState) -> jax.Array:
        """float32[D_obs]: the state observation the policy sees at this boundary."""
        return state.obs

    def step(self, state: ManiSkillState, actions, key) -> tuple[ManiSkillState, dict]:
        """Roll one chunk: restore ``state``, execute ``actions`` float[K, d_act], return the next state.

        info: "success" bool[K] (ManiSkill's per-step success), "reward" float32[K], "log_prob" float32[]
        (log density of the realised action noise, 0 without noise).
        """
        return self.step_with_edit(state, actions, key)

    def step_with_edit(self, state: ManiSkillState, actions, key, edit_actor: str | None = None,
                       edit_at=None, edit_values=None) -> tuple[ManiSkillState, dict]:
        """``step`` with an optional event inside the chunk: just before the low-level step whose
        elapsed count is ``edit_at`` (int32[]), the physics entries of actor ``edit_actor`` (static
        name, e.g. "cube") are set to ``edit_values`` float32[13] (pose p, q, linear and angular
        velocity). An ``edit_at`` outside this chunk's steps changes nothing.
        """
        K, A = self.chunk_len, self.layout.act_dim
        actions = jnp.asarray(actions, jnp.float32)
        if actions.shape != (K, A):
            raise ValueError(f"actions must have shape (chunk_len, act_dim) = ({K}, {A}), got {actions.shape}")
        noise_std = jnp.asarray(self.action_noise, jnp.float32)
        xi = jax.random.normal(key, (K, A), jnp.float32) * noise_std
        safe_std = jnp.where(noise_std > 0, noise_std, 1.0)
        log_prob = jnp.where(
            noise_std > 0,
            jnp.sum(-0.5 * (xi / safe_std) ** 2 - jnp.log(safe_std) - 0.5 * jnp.log(2 * jnp.pi)),
            0.0)
        shapes = self._record_shapes() + (jax.ShapeDtypeStruct((K,), jnp.bool_),
                                          jax.ShapeDtypeStruct((K,), jnp.float32))
        args = [state.physics, state.controller, state.elapsed, state.task, actions + xi]
        if edit_actor is None:
            fn = functools.partial(_host_step, self.handle)
        else:
            sl = self.layout.slice_of(edit_actor)
            edit_values = jnp.asarray(edit_values, jnp.float32)
            if edit_values.shape != (sl.stop - sl.start,):
                raise ValueError(f"edit_values must have shape ({sl.stop - sl.start},) for actor "
                                 f"{edit_actor!r}, got {edit_values.shape}")
            fn = functools.partial(_host_step_edit, self.handle, sl.start, sl.stop)
            args += [jnp.asarray(edit_at, jnp.int32), edit_values]
        out = jax.pure_callback(fn, shapes, *args, vmap_method="expand_dims")
        nxt = ManiSkillState(*out[:5])
        return nxt, {"success": out[5], "reward": out[6], "log_prob": log_prob}

    # ---- helpers ---------------------------------------------------------------------------
    def _record_shapes(self) -> tuple:
        L = self.layout
        return (jax.ShapeDtypeStruct((L.physics_dim,), jnp.float32),
                jax.ShapeDtypeStruct((L.controller_dim,), jnp.float32),
                jax.ShapeDtypeStruct((), jnp.int32),
                jax.ShapeDtypeStruct((L.task_dim,), jnp.float32),
                jax.ShapeDtypeStruct((L.obs_dim,), jnp.float32))

    def refresh(self, state: ManiSkillState) -> ManiSkillState:
        """Restore ``state`` and re-read it with its observation (after editing leaves by hand,
        e.g. moving the cube). Jittable and vmappable like ``step``."""
        out = jax.pure_callback(functools.partial(_host_refresh, self.handle), self._record_shapes(),
                                state.physics, state.controller, state.elapsed, state.task,
                                vmap_method="expand_dims")
        return ManiSkillState(*out)

    def reset(self, key) -> ManiSkillState:
        """A new episode with ManiSkill's own randomisation, seeded from ``key``. Jittable/vmappable
        (one host call for a vmapped batch of keys); the same key gives the same episode."""
        check_key(key)
        seed = jax.random.randint(key, (), 0, 2**31 - 1, dtype=jnp.int32)
        out = jax.pure_callback(functools.partial(_host_reset, self.handle), self._record_shapes(),
                                seed, vmap_method="expand_dims")
        return ManiSkillState(*out)


def make_world(env_id: str = "PickCube-v1", control_mode: str = "pd_ee_delta_pos", *,
               backend: str = "pool", num_workers: int | None = None, num_envs: int = 64,
               chunk_len: int = 8, action_noise: float = 0.0, env_kwargs: dict | None = None,
               reward_mode: str = "sparse", task_hook: str | None = None, seed: int = 0,
               **pool_kwargs) -> ManiSkillWorld:
    """Build a :class:`ManiSkillWorld` and its executor.

    backend: "local" (one physx_cpu env in this process), "pool" (``num_workers`` spawned physx_cpu
    workers), "ray" (``num_workers`` Ray actors, default 1, one physx_cpu env each: worldmodels.maniskill.ray_actors;
    ``address=`` joins a cluster), or "gpu" (one physx_cuda env with ``num_envs`` rows; needs a GPU and the PhysX GPU library).
    seed: the seed of the local or GPU simulator's first reset when it is built; every episode's
    randomisation comes from ``reset(key)``, so no result depends on it (pool and Ray workers build
    theirs with their index).
    ``pool_kwargs``: options of the pool and Ray executors (``slices_per_worker``, ``address``, ...); a TypeError
    for the local and GPU backends. Call ``world.close()`` when done (it stops worker processes).
    """
    check_pool_kwargs(pool_kwargs, backend)
    if int(chunk_len) < 1:
        raise ValueError(f"chunk_len must be >= 1, got {chunk_len}")
    check_build_seed(seed)
    if not np.isfinite(action_noise) or action_noise < 0:
        raise ValueError(f"action_noise must be finite and >= 0, got {action_noise}")
    spec = EnvSpec(env_id=env_id, control_mode=control_mode, reward_mode=reward_mode,
                   sim_backend="physx_cuda" if backend == "gpu" else "physx_cpu",
                   task_hook=task_hook, env_kwargs=tuple(sorted((env_kwargs or {}).items())))
    if backend == "local":
        from worldmodels.maniskill.pool import ManiSkillLocalExecutor

        executor = ManiSkillLocalExecutor(spec, seed=seed)
    elif backend in ("pool", "ray"):
        if task_hook is not None:  # workers import the module that registered the hook
            from worldmodels.maniskill.env import TASK_HOOKS

            module = TASK_HOOKS[task_hook].get.__module__
            mods = tuple(pool_kwargs.pop("hook_modules", ()))
            pool_kwargs["hook_modules"] = mods + ((module,) if module not in mods else ())
        if backend == "ray":  # one simulator per Ray actor (worldmodels.maniskill.ray_actors), local or on a cluster
            from worldmodels.maniskill.ray_actors import ManiSkillRayExecutor

            executor = ManiSkillRayExecutor(spec, num_actors=num_workers or 1, **pool_kwargs)
        else:
            from worldmodels.maniskill.pool import ManiSkillWorkerPool

            executor = ManiSkillWorkerPool(spec, num_workers=num_workers, **pool_kwargs)
    elif backend == "gpu":
        from worldmodels.maniskill.gpu import GpuExecutor

        executor = GpuExecutor(spec, num_envs=num_envs, seed=seed)
    else:
        raise ValueError(f"backend must be 'local', 'pool', 'ray' or 'gpu', got {backend!r}")
    return ManiSkillWorld(register_executor(executor), executor.layout, int(chunk_len),
                          jnp.float32(action_noise))
