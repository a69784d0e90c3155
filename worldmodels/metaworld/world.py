"""Meta-World (MuJoCo) as a world model for the jitted planner: ``MetaWorldWorld`` and ``make_world``.

A particle is a :class:`MetaWorldState`: ``sim`` the float64 record of :mod:`worldmodels.metaworld.sim`
(MuJoCo integration state + the episode's MjModel fields + Meta-World's Python-side task state),
carried bit for bit as uint32[2 D] (JAX runs without x64 here; the bits are what matter), the
episode's script float32[2] and the boundary observation float32[39].

``world.step(state, actions[K, 4], key)`` runs the K low-level steps of every (vmapped) particle in
ONE host call (``jax.pure_callback(..., vmap_method="expand_dims")``), which the executor
(``worldmodels.executors``: local / pool / ray, shared with the ManiSkill bridge) spreads over its
simulators; ``info = {"success": bool[K], "reward": float32[K]}`` with Meta-World's own success flag.
The key only feeds the mid-episode reposition (its candidate targets, when the script schedules
one inside the chunk); without an event the step ignores it and the world is deterministic.

The world object is a pytree without array leaves; the executor is static (an integer handle), as
in ``worldmodels.maniskill.world``. ``world.with_setting(s)`` is the same executor under another
setting (only ``reset`` differs: the setting is applied at reset; its script travels in the state).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psmc.keys import check_key
from worldmodels.executors import (OnRegisteredExecutor, check_build_seed, check_pool_kwargs, flatten_batch,
                                   register_executor, registered)
from worldmodels.metaworld.sim import ACT_DIM, OBS_DIM, REPOSITION_TRIES, SCRIPT_DIM, SETTINGS, SimLayout

CHUNK_LEN = 8


class MetaWorldState(NamedTuple):
    """One particle (leading batch axes allowed on every leaf).

    sim uint32[2 D] (the float64[D] record's bits), script float32[2] ([reposition_step, min_dist]),
    obs float32[39] (Meta-World's observation at this state).
    """

    sim: jax.Array
    script: jax.Array
    obs: jax.Array


def sim_to_bits(sim: np.ndarray) -> np.ndarray:
    """float64[..., D] -> uint32[..., 2D] (a view: bit for bit)."""
    sim = np.ascontiguousarray(sim, np.float64)
    return sim.view(np.uint32).reshape(sim.shape[:-1] + (2 * sim.shape[-1],))


def bits_to_sim(bits: np.ndarray) -> np.ndarray:
    """uint32[..., 2D] -> float64[..., D]."""
    bits = np.ascontiguousarray(bits, np.uint32)
    return bits.view(np.float64).reshape(bits.shape[:-1] + (bits.shape[-1] // 2,))


def _records_out(out: dict, bshape: tuple) -> tuple:
    sim = sim_to_bits(out["sim"])
    return (sim.reshape(bshape + sim.shape[1:]), out["script"].reshape(bshape + (SCRIPT_DIM,)).astype(np.float32),
            out["obs"].reshape(bshape + (OBS_DIM,)).astype(np.float32))


def _host_step(handle, sim, script, actions, u):
    bshape, (s, sc, a, uu) = flatten_batch((sim, script, actions, u), (1, 1, 2, 2))
    a = np.asarray(a, np.float32)
    if not np.all(np.isfinite(a)):
        raise ValueError("actions: non-finite values (NaN or inf) reached the Meta-World bridge")
    out = registered(handle).step({"sim": bits_to_sim(s), "script": np.asarray(sc, np.float32)}, a,
                                  {"u": np.asarray(uu, np.float32), "at": np.zeros(len(a)), "values": np.asarray(uu)})
    k = a.shape[1]
    return _records_out(out, bshape) + (out["success"].reshape(bshape + (k,)),
                                        out["reward"].reshape(bshape + (k,)).astype(np.float32))


def _host_reset(handle, setting, seeds):
    seeds = np.asarray(seeds)
    out = registered(handle).reset_many(seeds.reshape(-1), setting)
    return _records_out(out, seeds.shape)


@functools.partial(jax.tree_util.register_dataclass, data_fields=[],
                   meta_fields=["handle", "layout", "setting", "chunk_len", "episode_steps", "instruction"])
@dataclasses.dataclass(frozen=True)
class MetaWorldWorld(OnRegisteredExecutor):
    """WorldModel over one Meta-World v3 task and setting (see the module doc); build with :func:`make_world`.

    handle: executor handle; layout: :class:`worldmodels.metaworld.sim.SimLayout`; setting: the
    reset's setting; chunk_len: K; episode_steps: the benchmark's horizon for this task;
    instruction: a tuple of floats appended to every observation (the multi-task policy's task
    one-hot; empty: the plain 39-dim observation) (all static).
    """

    handle: int
    layout: SimLayout
    setting: str
    chunk_len: int
    episode_steps: int
    instruction: tuple = ()

    @property
    def task(self) -> str:
        return self.layout.task

    def observe(self, state: MetaWorldState) -> jax.Array:
        """float32[39]: Meta-World's observation at this state (goal visible); float32[39 + I] with
        the ``instruction`` appended when one is set."""
        if not self.instruction:
            return state.obs
        ins = jnp.broadcast_to(jnp.asarray(self.instruction, jnp.float32), state.obs.shape[:-1] + (len(self.instruction),))
        return jnp.concatenate([state.obs, ins], axis=-1)

    def step(self, state: MetaWorldState, actions, key) -> tuple[MetaWorldState, dict]:
        """Roll one chunk: actions float32[K, 4] -> (next state, {"success": bool[K], "reward": float32[K]}).

        ``key`` draws the candidate targets of a mid-episode reposition scheduled inside this chunk
        (``state.script``); otherwise unused.
        """
        K = self.chunk_len
        actions = jnp.asarray(actions, jnp.float32)
        if actions.shape != (K, ACT_DIM):
            raise ValueError(f"actions: expected shape (chunk_len, 4) = ({K}, {ACT_DIM}), got {actions.shape}")
        u = jax.random.uniform(key, (REPOSITION_TRIES, 2), jnp.float32)
        D2 = 2 * self.layout.size
        shapes = (jax.ShapeDtypeStruct((D2,), jnp.uint32), jax.ShapeDtypeStruct((SCRIPT_DIM,), jnp.float32),
                  jax.ShapeDtypeStruct((OBS_DIM,), jnp.float32), jax.ShapeDtypeStruct((K,), jnp.bool_),
                  jax.ShapeDtypeStruct((K,), jnp.float32))
        out = jax.pure_callback(functools.partial(_host_step, self.handle), shapes, state.sim, state.script,
                                actions, u, vmap_method="expand_dims")
        return MetaWorldState(*out[:3]), {"success": out[3], "reward": out[4]}

    def reset(self, key) -> MetaWorldState:
        """A new episode of this setting, seeded from ``key`` (jittable, vmappable: one host call)."""
        check_key(key)
        seed = jax.random.randint(key, (), 0, 2**31 - 1, dtype=jnp.int32)
        D2 = 2 * self.layout.size
        shapes = (jax.ShapeDtypeStruct((D2,), jnp.uint32), jax.ShapeDtypeStruct((SCRIPT_DIM,), jnp.float32),
                  jax.ShapeDtypeStruct((OBS_DIM,), jnp.float32))
        out = jax.pure_callback(functools.partial(_host_reset, self.handle, self.setting), shapes, seed,
                                vmap_method="expand_dims")
        return MetaWorldState(*out)

    def with_setting(self, setting: str, episode_steps: int | None = None, instruction=None) -> "MetaWorldWorld":
        """The same executor under another setting (optionally another horizon and instruction: finite numbers)."""
        _check_setting(setting, self.layout)
        _check_episode_steps(episode_steps)
        if instruction is not None:
            try:
                values = tuple(float(x) for x in np.asarray(instruction, dtype=np.float64).reshape(-1))
            except (TypeError, ValueError):
                values = (float("nan"),)
            if not all(map(np.isfinite, values)):
                raise ValueError(f"instruction: expected finite numbers (e.g. the task one-hot), got {instruction!r}")
            instruction = values
        return dataclasses.replace(
            self, setting=setting, episode_steps=self.episode_steps if episode_steps is None else int(episode_steps),
            instruction=self.instruction if instruction is None else instruction)


# episodes long enough for each task's scripted expert (docs/metaworld.md: first successes measured)
EPISODE_STEPS = {"pick-place-v3": 120, "push-v3": 120, "drawer-open-v3": 160, "button-press-topdown-v3": 120}
DEFAULT_EPISODE_STEPS = 160


def _check_episode_steps(episode_steps) -> None:
    integer = isinstance(episode_steps, (int, np.integer)) and not isinstance(episode_steps, bool)
    if episode_steps is not None and (not integer or episode_steps < 1):
        raise ValueError(f"episode_steps: expected an int >= 1 or None, got {episode_steps!r}")


def _check_setting(setting: str, layout: SimLayout) -> None:
    if setting not in SETTINGS:
        raise ValueError(f"setting: unknown setting {setting!r}; known: {SETTINGS}")
    if setting == "mid_episode_reposition" and not layout.has_free_object:
        raise ValueError(f"setting: 'mid_episode_reposition' moves a free object; task {layout.task!r} has none")


def make_world(task: str = "pick-place-v3", setting: str = "training", *, backend: str = "local",
               num_workers: int | None = None, chunk_len: int = CHUNK_LEN, seed: int = 0,
               episode_steps: int | None = None, rewards: bool = False, **executor_kwargs) -> MetaWorldWorld:
    """A :class:`MetaWorldWorld` for any Meta-World v3 ``task`` (MT1, goal visible) and ``setting``.

    backend: "local" (one env in this process), "pool" (``num_workers`` spawned processes; default:
    the CPU cores), "ray" (``num_workers`` Ray actors, default 1; ``address=`` joins a cluster).
    seed: the seed of the local simulator's first reset when it is built; every episode's randomisation
    comes from ``reset(key)``, so no result depends on it (pool and Ray workers build theirs with their index).
    ``executor_kwargs`` go to the executor (e.g. ``slices_per_worker``, ``step_timeout``: a TypeError for the
    local backend) and to the simulator factory (``warm_start``, ``restore_py``: the planted bugs of the exactness
    tests).
    rewards: False (default, what planners need): info["reward"] is 0 and, for the tasks of
    ``worldmodels.metaworld.sim.SUCCESS_ONLY``, only Meta-World's success criterion is evaluated per
    step (not its shaped reward); True: Meta-World's full ``evaluate_state`` and its reward.
    Call ``world.close()`` when done.
    """
    from worldmodels import executors
    from worldmodels.metaworld.sim import MetaWorldSims, task_names

    if not isinstance(task, str) or task not in task_names():
        raise ValueError(f"task: unknown Meta-World v3 task {task!r}; known: {', '.join(task_names())}")
    if setting not in SETTINGS:
        raise ValueError(f"setting: unknown setting {setting!r}; known: {SETTINGS}")
    if not isinstance(chunk_len, int) or isinstance(chunk_len, bool) or chunk_len < 1:
        raise ValueError(f"chunk_len: expected an int >= 1, got {chunk_len!r}")
    check_build_seed(seed)
    _check_episode_steps(episode_steps)
    factory = MetaWorldSims(task, warm_start=executor_kwargs.pop("warm_start", True),
                            restore_py=executor_kwargs.pop("restore_py", True), rewards=bool(rewards))
    check_pool_kwargs(executor_kwargs, backend)
    if backend == "local":
        executor = executors.LocalExecutor(factory, seed=seed)
    elif backend == "pool":
        executor = executors.WorkerPool(factory, num_workers=num_workers, **executor_kwargs)
    elif backend == "ray":
        executor = executors.RayActorExecutor(factory, num_workers or 1, **executor_kwargs)
    else:
        raise ValueError(f"backend: expected 'local', 'pool' or 'ray', got {backend!r}")
    steps = int(episode_steps if episode_steps is not None else EPISODE_STEPS.get(task, DEFAULT_EPISODE_STEPS))
    try:
        _check_setting(setting, executor.layout)
    except ValueError:
        executor.close()
        raise
    return MetaWorldWorld(register_executor(executor), executor.layout, setting, int(chunk_len), steps)
