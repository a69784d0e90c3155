"""A scripted, noisy, reactive expert for the toy world and its demonstrations (training setting only).

The expert reads the true ``ToyState`` every low-level step (it is not a chunk policy):

- target resting in the target receptacle: stay, gripper open;
- holding the target: carry it at ``carry_speed`` towards the place point (receptacle centre +
  grasp offset) with the gripper closed; open when within ``release_tol``;
- holding something else: open;
- otherwise: open if closed; move towards the grasp point (object + identity offset) at full speed;
  once within ``close_tol`` take the last step exactly onto it and close.

Gaussian noise of std ``noise`` is added to (dx, dy) of every action, so demonstrations cover
states near the expert's path, including failed grasps and slips that it then recovers from.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from worldmodels.toy import ToyState, ToyWorld


class ExpertConfig(NamedTuple):
    carry_speed: float = 0.5
    approach_speed: float = 1.0
    close_tol: float = 0.03
    release_tol: float = 0.02
    noise: float = 0.1


def _towards(delta: jax.Array, v_max: jax.Array, speed: float) -> jax.Array:
    """float[2] action that moves by delta in one step if possible, at most ``speed`` in norm."""
    a = delta / v_max
    n = jnp.linalg.norm(a)
    return a * jnp.minimum(1.0, speed / jnp.maximum(n, 1e-9))


def expert_action(world: ToyWorld, state: ToyState, key: jax.Array, config: ExpertConfig = ExpertConfig()) -> jax.Array:
    """float[3] noisy expert action (dx, dy, grip) in [-1, 1] for one low-level step."""
    tgt = state.target_obj
    g = state.gripper
    off = world.grasp_offset[state.obj_id[tgt]]
    grasp_pt = state.obj_pos[tgt] + off
    place_pt = state.rec_pos[state.target_rec] + off
    done = world.success(state)
    holding_target = state.held == tgt
    holding_other = (state.held >= 0) & ~holding_target

    d_place = place_pt - g
    at_place = jnp.linalg.norm(d_place) < config.release_tol
    carry = jnp.concatenate([_towards(d_place, world.v_max, config.carry_speed), jnp.ones(1)])
    release = jnp.array([0.0, 0.0, -1.0])
    carry_or_release = jnp.where(at_place, release, carry)

    d_grasp = grasp_pt - g
    near = (jnp.linalg.norm(d_grasp) < config.close_tol) & ~state.closed
    approach = jnp.concatenate([_towards(d_grasp, world.v_max, config.approach_speed), -jnp.ones(1)])
    close = jnp.concatenate([_towards(d_grasp, world.v_max, config.approach_speed), jnp.ones(1)])
    fetch = jnp.where(near, close, approach)

    a = jnp.where(done, release, jnp.where(holding_target, carry_or_release, jnp.where(holding_other, release, fetch)))
    noise = config.noise * jax.random.normal(key, (2,))
    a = a.at[:2].add(jnp.where(done, 0.0, 1.0) * noise)
    return jnp.clip(a, -1.0, 1.0)


class Demonstrations(NamedTuple):
    """Expert rollouts: obs float[E, T, obs_dim] (clean for the training setting, as the policy sees
    them), actions float[E, T, 3], success bool[E, T]."""

    obs: jax.Array
    actions: jax.Array
    success: jax.Array


def rollout_expert(world: ToyWorld, key: jax.Array, config: ExpertConfig = ExpertConfig()) -> Demonstrations:
    """One episode of ``world.episode_steps`` low-level steps (unbatched leaves [T, ...])."""
    k_reset, k_run = jax.random.split(key)
    state = world.reset(k_reset)

    def body(s, k):
        k_act, k_step = jax.random.split(k)
        obs = world.observe(s)
        a = expert_action(world, s, k_act, config)
        s, ok, _ = world.step_once(s, a, k_step)
        return s, (obs, a, ok)

    _, (obs, actions, ok) = jax.lax.scan(body, state, jax.random.split(k_run, world.episode_steps))
    return Demonstrations(obs, actions, ok)


def generate_demonstrations(world: ToyWorld, key: jax.Array, num_episodes: int, config: ExpertConfig = ExpertConfig()) -> Demonstrations:
    """``num_episodes`` expert episodes, vmapped (deterministic for ``key``)."""
    if not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"num_episodes: expected a positive int, got {num_episodes!r}")
    keys = jax.random.split(key, num_episodes)
    return jax.jit(jax.vmap(lambda k: rollout_expert(world, k, config)))(keys)


def chunk_dataset(demos: Demonstrations, chunk_len: int) -> tuple[jax.Array, jax.Array]:
    """Behaviour-cloning pairs from every step t with a full chunk ahead:
    obs float[E * (T - K + 1), obs_dim] and action chunks float[E * (T - K + 1), K, 3]."""
    E, T, _ = demos.actions.shape
    starts = jnp.arange(T - chunk_len + 1)
    idx = starts[:, None] + jnp.arange(chunk_len)[None, :]  # [S, K]
    chunks = demos.actions[:, idx]  # [E, S, K, 3]
    obs = demos.obs[:, starts]
    return obs.reshape(-1, obs.shape[-1]), chunks.reshape(-1, chunk_len, demos.actions.shape[-1])
