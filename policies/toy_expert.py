"""A scripted, noisy, reactive expert for the toy world and its demonstrations (training setting only).

The expert reads the true ``ToyState`` every low-level step (it is not a chunk policy):

- target resting in the target receptacle: stay, gripper open;
- holding the target: carry it at ``carry_speed`` towards the place point (receptacle centre +
  grasp offset) with the gripper closed; open when within ``release_tol``;
- holding something else: open;
- otherwise: open if closed; move towards the grasp point (object + identity offset) at full speed;
  once within ``close_tol`` take the last step exactly onto it and close.

A chunk label is the expert's K-step plan rolled out in imagination (:func:`expert_chunk`), and
demonstrations are executed chunk by chunk, as the chunk policy will act (:func:`rollout_expert`).

Gaussian noise of std ``noise`` is added to (dx, dy) of every action: the expert's own jitter,
part of the recorded label. On top of that come disturbances in the style of DART that are
executed but *not* recorded: Gaussian (dx, dy) noise of std ``disturbance`` and, with probability
``grip_flip`` per step, a flipped grip command. So the data cover states off the expert's path,
including failed grasps, drops and closed-empty grippers, labelled with how the expert recovers.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from worldmodels.toy import ToyState, ToyWorld


class ToyExpertConfig(NamedTuple):
    carry_speed: float = 0.5
    approach_speed: float = 1.0
    close_tol: float = 0.03
    release_tol: float = 0.02
    noise: float = 0.03
    disturbance: float = 0.1
    grip_flip: float = 0.03


def _towards(delta: jax.Array, v_max: jax.Array, speed: float) -> jax.Array:
    """float[2] action that moves by delta in one step if possible, at most ``speed`` in norm."""
    a = delta / v_max
    n = jnp.linalg.norm(a)
    return a * jnp.minimum(1.0, speed / jnp.maximum(n, 1e-9))


def expert_action(world: ToyWorld, state: ToyState, key: jax.Array,
                  config: ToyExpertConfig = ToyExpertConfig()) -> jax.Array:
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


def expert_chunk(world: ToyWorld, state: ToyState, key: jax.Array,
                 config: ToyExpertConfig = ToyExpertConfig()) -> jax.Array:
    """float[K, 3]: the expert's open-loop plan for the next chunk from ``state``.

    The reactive expert is rolled out for K steps in imagination (the same world with fresh
    randomness from ``key``), and its actions are returned. Executed open loop this plan succeeds
    as often as the reactive expert in the training setting, so it is the chunk-level label a
    chunk policy can actually imitate: its randomness (e.g. whether the imagined grasp held)
    becomes the spread of the label distribution."""

    def body(s, k):
        k_act, k_step = jax.random.split(k)
        a = expert_action(world, s, k_act, config)
        s, _, _ = world.step_once(s, a, k_step)
        return s, a

    return jax.lax.scan(body, state, jax.random.split(key, world.chunk_len))[1]


class Demonstrations(NamedTuple):
    """Expert rollouts: obs float[E, T, obs_dim] (as the policy sees them), chunks float[E, T, K, 3]
    (the label at every step: the expert's imagined plan from that state), success bool[E, T]."""

    obs: jax.Array
    chunks: jax.Array
    success: jax.Array


def rollout_expert(world: ToyWorld, key: jax.Array, config: ToyExpertConfig = ToyExpertConfig()) -> Demonstrations:
    """One episode (unbatched leaves [T, ...]) executed the way a chunk policy acts: at every
    boundary the expert's plan is fixed and executed open loop for K steps, with unrecorded
    disturbances (``disturbance`` on (dx, dy), grip flips with probability ``grip_flip``). Every
    visited state is labelled with a fresh expert plan (DAgger-style coverage of the states an
    open-loop chunk reaches, e.g. a closed, empty gripper after a failed grasp)."""
    k_reset, k_run = jax.random.split(key)
    state = world.reset(k_reset)
    K = world.chunk_len

    def body(carry, k):
        s, plan = carry
        k_label, k_step, k_flip, k_dist = jax.random.split(k, 4)
        obs = world.observe(s)
        label = expert_chunk(world, s, k_label, config)
        plan = jnp.where(s.t % K == 0, label, plan)
        a = plan[s.t % K]
        flip = jax.random.bernoulli(k_flip, config.grip_flip)
        a = a.at[2].multiply(jnp.where(flip, -1.0, 1.0))
        a = a.at[:2].add(config.disturbance * jax.random.normal(k_dist, (2,)))
        s, ok, _ = world.step_once(s, a, k_step)
        return (s, plan), (obs, label, ok)

    init = (state, jnp.zeros((K, world.action_dim)))
    _, (obs, chunks, ok) = jax.lax.scan(body, init, jax.random.split(k_run, world.episode_steps))
    return Demonstrations(obs, chunks, ok)


def generate_demonstrations(world: ToyWorld, key: jax.Array, num_episodes: int,
                            config: ToyExpertConfig = ToyExpertConfig()) -> Demonstrations:
    """``num_episodes`` expert episodes, vmapped (deterministic for ``key``)."""
    if not isinstance(num_episodes, int) or isinstance(num_episodes, bool) or num_episodes < 1:
        raise ValueError(f"num_episodes: expected a positive int, got {num_episodes!r}")
    return _generate(world, jax.random.split(key, num_episodes), config)


@partial(jax.jit, static_argnames="config")
def _generate(world: ToyWorld, keys: jax.Array, config: ToyExpertConfig) -> Demonstrations:
    # module-level and jitted with the world traced: one compilation per (num_episodes, config)
    return jax.vmap(lambda k: rollout_expert(world, k, config))(keys)


def chunk_dataset(demos: Demonstrations) -> tuple[jax.Array, jax.Array]:
    """Behaviour-cloning pairs: obs float[E * T, obs_dim] and action chunks float[E * T, K, 3]."""
    E, T, K, d = demos.chunks.shape
    return demos.obs.reshape(E * T, -1), demos.chunks.reshape(E * T, K, d)
