"""The closed-loop episode runner, generic over any (world, policy) pair.

Protocol: the real environment is ``world`` (``reset(key)``, ``observe(state)``,
``step(state, actions, key) -> (state, info)`` with ``info["success"]`` bool[K]). At a replanning
boundary the method's planner picks a plan of L chunks from the current TRUE state using
``model_world`` (the planners' world model: in a benchmark, the environment itself for ``clone``,
the same simulator with redrawn noise for ``resampled``, see ``worldmodels.clone``); the runner
executes the plan's chunks in the real environment and replans after ``replan_every`` chunks (or
when the plan is used up). Decoding methods have L = 1: they sample one chunk from the current real
observation at every boundary (closed-loop decoding).

Common random numbers: the keys of an episode depend only on (seed, setting, episode index), never
on the method, so the same episode index gives every method the same initial state and the same
environment noise stream (chunk m uses the m-th environment key, or, for a clonable environment,
the m-th split of the stream its reset key seeded).
"""
from __future__ import annotations

import math
import time
import zlib
from typing import Any, NamedTuple

import jax
import numpy as np

from bench.methods import Planner


class EpisodeKeys(NamedTuple):
    reset: np.ndarray     # uint32[2]
    env: np.ndarray       # uint32[C, 2]: the environment key of chunk m
    plan: np.ndarray      # uint32[C, 2]: the planner key at boundary m


def setting_index(setting: str) -> int:
    """A stable int31 from a setting name (keys differ between settings, not between methods)."""
    return zlib.crc32(setting.encode()) % (2**31)


def episode_keys(seed: int, setting: str, episode: int, num_chunks: int) -> EpisodeKeys:
    """The keys of one episode: depend on (seed, setting, episode) only (common random numbers)."""
    base = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), setting_index(setting)), episode)
    reset, env, plan = jax.random.split(base, 3)
    return EpisodeKeys(np.asarray(reset), np.asarray(jax.random.split(env, num_chunks)),
                       np.asarray(jax.random.split(plan, num_chunks)))


@jax.jit
def _reset(world, key):
    return world.reset(key)


@jax.jit
def _execute_chunk(policy, world, state, tokens, key):
    """One chunk of the real environment: decode int32[J] tokens, step K low-level steps."""
    state, info = world.step(state, policy.decode(tokens), key)
    return state, info["success"]


def episode_shape(world, episode_steps: int | None = None, chunk_len: int | None = None) -> tuple[int, int, int]:
    """(episode_steps T, chunk_len K, chunks C = ceil(T / K)) from the world's attributes or overrides."""
    steps = int(episode_steps if episode_steps is not None else world.episode_steps)
    k = int(chunk_len if chunk_len is not None else world.chunk_len)
    if steps < 1:
        raise ValueError(f"episode_steps must be >= 1, got {steps}")
    if k < 1:
        raise ValueError(f"chunk_len must be >= 1, got {k}")
    return steps, k, math.ceil(steps / k)


def check_replan_every(replan_every: int, plan_chunks: int, method: str) -> None:
    if not isinstance(replan_every, int) or replan_every < 1:
        raise ValueError(f"replan_every must be an int >= 1, got {replan_every!r}")
    if plan_chunks > 1 and replan_every > plan_chunks:
        raise ValueError(f"replan_every ({replan_every}) exceeds the planning horizon of {method!r} "
                         f"({plan_chunks} chunks): a plan cannot be executed past its end")


def run_episode(planner: Planner, world: Any, policy: Any, keys: EpisodeKeys, *, replan_every: int,
                episode_steps: int, model_world: Any = None) -> dict:
    """Runs one closed-loop episode and returns its record fields.

    Returns ``success`` (list of 0/1 per low-level step, length ``episode_steps``), ``wall_s`` (wall
    clock of the whole episode: reset, planning, execution, host transfers), ``num_plans`` and
    ``diagnostics`` (planner diagnostics averaged over the episode's plans). Plans are brought to
    the host before execution, as a robot would need them, so timing includes every sync.
    """
    model_world = world if model_world is None else model_world
    num_chunks = keys.env.shape[0]
    diag_sums: dict[str, float] = {}
    flags = []
    plans = 0
    t0 = time.perf_counter()
    state = _reset(world, keys.reset)
    plan, used = None, 0
    for m in range(num_chunks):
        if plan is None or used >= min(replan_every, plan.shape[0]):
            tokens, diag = planner(keys.plan[m], policy, model_world, state)
            plan, used = np.asarray(tokens), 0
            plans += 1
            for k, v in diag.items():
                diag_sums[k] = diag_sums.get(k, 0.0) + float(v)
        state, success = _execute_chunk(policy, world, state, plan[used], keys.env[m])
        flags.append(np.asarray(success, dtype=bool).reshape(-1))
        used += 1
    wall = time.perf_counter() - t0
    success = np.concatenate(flags)[:episode_steps]
    if success.size != episode_steps:
        raise ValueError(f"the world produced {success.size} success flags over {num_chunks} chunks, "
                         f"fewer than episode_steps={episode_steps}")
    return {
        "success": [int(s) for s in success],
        "wall_s": wall,
        "num_plans": plans,
        "diagnostics": {k: v / plans for k, v in diag_sums.items()},
    }


def warm_up(planner: Planner, world: Any, policy: Any, *, model_world: Any = None, seed: int = 0) -> float:
    """Compiles (and runs once) reset, the planner and one executed chunk; returns the seconds taken.

    Called before the timed episodes of a setting so that compilation is excluded from latency.
    """
    model_world = world if model_world is None else model_world
    keys = episode_keys(seed, "warm-up", 0, 1)
    t0 = time.perf_counter()
    state = _reset(world, keys.reset)
    tokens, diag = planner(keys.plan[0], policy, model_world, state)
    out = _execute_chunk(policy, world, state, np.asarray(tokens)[0], keys.env[0])
    jax.block_until_ready((out, diag))
    return time.perf_counter() - t0
