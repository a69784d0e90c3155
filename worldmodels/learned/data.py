"""Logged transitions for the learned toy world model: the base policy plus exploration noise, and
the planner's own executed episodes (data aggregation).

An episode runs in the real toy world chunk by chunk, as the benchmark's baseline does: at each of
the 10 boundaries the policy's chunk is sampled with ``psmc.sample_chunk`` at a temperature drawn
once per episode from ``temperatures`` (psmc proposes at 1/a_m between 1 and 1/alpha, MH at 0.6),
and with probability ``noisy_chunk_prob`` the chunk is perturbed before it is executed: Gaussian
noise of std ``action_noise`` on (dx, dy) of every step and a flipped grip command with probability
``grip_flip`` per step, so the data also hold failed grasps, drops, pushes and recoveries. The
*executed* (perturbed, clipped) actions are recorded with the boundary states around them.
Deterministic for a key; collected in one jitted ``vmap`` x ``scan``.

``collect_planned_transitions``: episodes in the real world whose every chunk is the first chunk of
a Power-SMC plan made in a world model from the real state (receding horizon), with no exploration
noise: the states the planner itself visits, for refitting the model on them (data aggregation, as
DAgger does for policies: Ross et al. 2011).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import psmc
from worldmodels.rollout import Unrolled, unroll
from worldmodels.toy import ToyState


class Exploration(NamedTuple):
    """Exploration noise of the data collection (traced numbers; see the module docstring).
    temperatures: float[n] choices, one drawn per episode."""

    temperatures: Any = (0.4, 0.6, 1.0)
    noisy_chunk_prob: float = 0.3
    action_noise: float = 0.3
    grip_flip: float = 0.05


class Transitions(NamedTuple):
    """Boundary-to-boundary transitions, leaves with leading axis S (flattened episodes x chunks).

    state, next_state: ToyState; actions float[S, K, 3] (executed); success bool[S, K] (per step);
    episode int32[S] (index of the episode the transition came from, for held-out splits);
    chunk int32[S] (boundary index m)."""

    state: ToyState
    actions: jax.Array
    next_state: ToyState
    success: jax.Array
    episode: jax.Array
    chunk: jax.Array


def _explore(key, actions, exploration: Exploration):
    k_on, k_noise, k_flip = jax.random.split(key, 3)
    on = jax.random.bernoulli(k_on, exploration.noisy_chunk_prob)
    noise = exploration.action_noise * jax.random.normal(k_noise, actions[:, :2].shape)
    flip = jax.random.bernoulli(k_flip, exploration.grip_flip, actions[:, 2].shape)
    noisy = actions.at[:, :2].add(noise).at[:, 2].multiply(jnp.where(flip, -1.0, 1.0))
    return jnp.clip(jnp.where(on, noisy, actions), -1.0, 1.0)


def _transitions(out: Unrolled) -> tuple:
    """(states, actions, next states, success bool[C, K]) of one unrolled episode."""
    return out.states, out.actions, out.next_states, out.info["success"]


@jax.jit
def _collect(world, policy, keys, exploration: Exploration):
    temperatures = jnp.asarray(exploration.temperatures, jnp.float32)

    def episode(key):
        k_reset, k_temp, k_run = jax.random.split(key, 3)
        temperature = temperatures[jax.random.randint(k_temp, (), 0, temperatures.shape[0])]

        def act(s, k):
            k_pol, k_exp, k_step = jax.random.split(k, 3)
            tokens = psmc.sample_chunk(k_pol, policy, world.observe(s), temperature)
            return _explore(k_exp, policy.decode(tokens), exploration), k_step

        return _transitions(unroll(world, act, world.reset(k_reset), jax.random.split(k_run, world.num_chunks))[1])

    return jax.vmap(episode)(keys)


@jax.jit
def _collect_planned(world, model, policy, keys, config):
    def episode(key):
        k_reset, k_run = jax.random.split(key)

        def act(s, k):
            k_plan, k_pick, k_step = jax.random.split(k, 3)
            plan = psmc.select_plan(k_pick, psmc.power_smc(k_plan, policy, model, s, config))
            return policy.decode(plan[0]), k_step

        return _transitions(unroll(world, act, world.reset(k_reset), jax.random.split(k_run, world.num_chunks))[1])

    return jax.vmap(episode)(keys)


def _flatten(parts, num_episodes: int) -> Transitions:
    states, actions, nexts, success = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:num_episodes], *parts)
    E, C = actions.shape[:2]
    flat = lambda tree: jax.tree_util.tree_map(lambda x: x.reshape(E * C, *x.shape[2:]), tree)
    idx = jnp.arange(E * C, dtype=jnp.int32)
    return Transitions(flat(states), flat(actions), flat(nexts), flat(success), idx // C, idx % C)


def _batched_keys(key, num_episodes: int, batch_episodes: int):
    """(keys padded to a multiple of the batch, batch): fixed-size calls compile once whatever
    num_episodes is; episode i always uses key i."""
    if not isinstance(num_episodes, int) or isinstance(num_episodes, bool) or num_episodes < 1:
        raise ValueError(f"num_episodes: expected a positive int, got {num_episodes!r}")
    keys = jax.random.split(key, num_episodes)
    batch = min(num_episodes, batch_episodes)
    pad = -num_episodes % batch
    return (jnp.concatenate([keys, keys[:pad]]) if pad else keys), batch


def collect_planned_transitions(world, model, policy, key: jax.Array, num_episodes: int,
                                config: psmc.PowerSMCConfig, batch_episodes: int = 64) -> Transitions:
    """``num_episodes`` episodes in ``world`` (a bare ToyWorld) executing, at every chunk, the first
    chunk of ``psmc.power_smc`` planned in ``model`` (a world model over bare ToyStates, e.g. a
    LearnedWorld of the same setting) from the real state; flattened as ``collect_transitions``."""
    keys, batch = _batched_keys(key, num_episodes, batch_episodes)
    parts = [_collect_planned(world, model, policy, keys[i:i + batch], config) for i in range(0, keys.shape[0], batch)]
    return _flatten(parts, num_episodes)


def concatenate(*parts: Transitions) -> Transitions:
    """One Transitions of several, episode indices renumbered to stay distinct (part k's after part k-1's)."""
    out, offset = [], 0
    for p in parts:
        out.append(p._replace(episode=p.episode + offset))
        offset += int(jnp.max(p.episode)) + 1
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *out)


def collect_transitions(world, policy, key: jax.Array, num_episodes: int,
                        exploration: Exploration = Exploration(), batch_episodes: int = 256) -> Transitions:
    """``num_episodes`` episodes of ``policy`` (+ exploration) in ``world`` (a bare ToyWorld),
    flattened to S = num_episodes * num_chunks transitions (episode-major). Episodes run in jitted
    calls of ``batch_episodes`` (the result does not depend on it: episode i uses key i)."""
    if not 0.0 <= exploration.noisy_chunk_prob <= 1.0:
        raise ValueError(f"exploration.noisy_chunk_prob: expected in [0, 1], got {exploration.noisy_chunk_prob!r}")
    if not 0.0 <= exploration.grip_flip <= 1.0:
        raise ValueError(f"exploration.grip_flip: expected in [0, 1], got {exploration.grip_flip!r}")
    if exploration.action_noise < 0:
        raise ValueError(f"exploration.action_noise: expected >= 0, got {exploration.action_noise!r}")
    if len(exploration.temperatures) < 1 or min(exploration.temperatures) <= 0:
        raise ValueError(f"exploration.temperatures: expected positive temperatures, got {exploration.temperatures!r}")
    exploration = Exploration(tuple(float(t) for t in exploration.temperatures), *map(float, exploration[1:]))
    keys, batch = _batched_keys(key, num_episodes, batch_episodes)
    parts = [_collect(world, policy, keys[i:i + batch], exploration) for i in range(0, keys.shape[0], batch)]
    return _flatten(parts, num_episodes)


def subset(transitions: Transitions, mask: jax.Array) -> Transitions:
    """The transitions where ``mask`` bool[S] holds (host-side selection)."""
    idx = np.flatnonzero(np.asarray(mask))
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)[idx]), transitions)
