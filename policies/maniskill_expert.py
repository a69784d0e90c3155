"""A scripted PickCube-v1 expert on state observations (``pd_ee_delta_pos`` control), in JAX.

Observation layout of PickCube-v1 ``obs_mode="state"`` (42 entries, probed from ManiSkill 3.0.1):
qpos[0:9], qvel[9:18], is_grasped[18], tcp_pose[19:26] (p, q), goal_pos[26:29], obj_pose[29:36],
tcp_to_obj[36:39], obj_to_goal[39:42]. Action: (dx, dy, dz) in [-1, 1] (x 0.1 m end-effector
displacement target), gripper in [-1, 1] (-1 closed, +1 open).

The expert is reactive (a function of the current observation only, no memory) and, apart from the
gripper, continuous in the observation, so that a learner can clone it:
not grasped -> a funnel onto the cube: the target is above the cube centre at a height that grows
smoothly with the xy misalignment (``hover`` above it when misaligned by ``funnel`` or more, the
centre when within ``xy_tol``), sideways motion slowed while the tcp is below that height (rise
before sweeping, so the cube is not pushed), close the gripper when the fingertips surround the
cube centre; fingers closed on nothing -> rise and open again (re-grasp);
grasped -> carry the cube to the goal, slowing down smoothly within ``settle`` of it so the arm
comes to rest (success requires a static robot).

Demonstrations (:func:`collect_demonstrations`) run the expert closed loop with DART-style Gaussian
noise on the EXECUTED motion (labels stay the clean expert action) on the training setting only.
``noise_every=1``: noise at every step; ``noise_every=P > 1``: a kick of std ``noise`` every P-th step
(phase random per episode), clean steps in between. Each step t gives one example (obs_t, clean
expert actions t .. t+K-1). When no kick happens at steps t .. t+K-2, those labels ARE the expert's
chunk plan from s_t (physics and expert are deterministic: executing the labels from s_t reproduces
the recorded states), which :func:`chunk_examples` can keep alone (``plan_only``).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from worldmodels.rollout import unroll

QPOS, IS_GRASPED, TCP, GOAL, OBJ = slice(0, 9), 18, slice(19, 22), slice(26, 29), slice(29, 32)


@dataclasses.dataclass(frozen=True)
class PickCubeExpertConfig:
    gain: float = 1.0          # action = clip(gain * error / 0.1)
    hover: float = 0.05        # approach height above the cube centre when misaligned (m)
    xy_tol: float = 0.006      # xy misalignment below which the tcp descends to the cube centre (m)
    funnel: float = 0.025      # xy misalignment from which the approach height is ``hover`` (m)
    z_tol: float = 0.008       # close the gripper when the tcp is this close to the cube centre (m)
    settle: float = 0.03       # distance to the goal within which the carry slows down, to half speed (m)
    noise: float = 0.1         # DART noise std on executed (dx, dy, dz) in action units
    noise_every: int = 1       # 1: noise at every step; P > 1: one kick every P steps (random phase)


def expert_action(obs: jax.Array, config: PickCubeExpertConfig = PickCubeExpertConfig()) -> jax.Array:
    """float32[4] clean expert action for a PickCube state observation float32[42]."""
    obs = jnp.asarray(obs, jnp.float32)
    tcp, goal, cube = obs[TCP], obs[GOAL], obs[OBJ]
    grasped = obs[IS_GRASPED] > 0.5
    fingers = obs[7] + obs[8]  # finger opening (m); ~0.08 open
    xy_err = jnp.linalg.norm(cube[:2] - tcp[:2])
    # not grasped: the funnel (target height above the cube centre grows with the misalignment)
    far = jnp.clip((xy_err - config.xy_tol) / (config.funnel - config.xy_tol), 0.0, 1.0)
    target = jnp.concatenate([cube[:2], (cube[2] + config.hover * far)[None]])
    below = jnp.clip((target[2] - tcp[2]) / 0.02, 0.0, 1.0)  # how far the tcp is below the funnel
    move_free = (target - tcp) * jnp.array([1.0 - 0.7 * below, 1.0 - 0.7 * below, 1.0])
    at_cube = (xy_err < config.xy_tol + 0.002) & (jnp.abs(tcp[2] - cube[2]) < config.z_tol)
    missed = (~grasped) & (fingers < 0.01)  # closed on nothing: rise, open and retry
    grip_free = jnp.where(at_cube & ~missed, -1.0, 1.0)
    # grasped: carry to the goal, slowing down near it
    dist = jnp.linalg.norm(goal - cube)
    carry_gain = jnp.clip(dist / config.settle, 0.5, 1.0)
    move = jnp.where(grasped, carry_gain * (goal - tcp), move_free)
    move = jnp.where(missed, jnp.array([0.0, 0.0, 0.03]), move)
    grip = jnp.where(grasped, -1.0, grip_free)
    xyz = jnp.clip(config.gain * move / 0.1, -1.0, 1.0)
    return jnp.concatenate([xyz, grip[None]]).astype(jnp.float32)


def _rollout(world1, config: PickCubeExpertConfig, steps: int):
    """jit(vmap) closed-loop expert episodes on a chunk_len=1 world: (key[E]) -> obs, clean, success, kicked
    (``worldmodels.rollout.unroll``, one step per chunk; the executed action is the clean one with
    noise added every ``noise_every`` steps)."""

    every = int(config.noise_every)

    def episode(key):
        k_reset, k_noise, k_phase = jax.random.split(key, 3)
        phase = jax.random.randint(k_phase, (), 0, every)

        def act(s, xs):
            k, t = xs
            obs = world1.observe(s)
            clean = expert_action(obs, config)
            kick = (t + phase) % every == 0
            noisy = clean.at[:3].add(jnp.where(kick, config.noise, 0.0) * jax.random.normal(k, (3,)))
            return jnp.clip(noisy, -1.0, 1.0)[None], k, (obs, clean, kick & (config.noise > 0))

        _, out = unroll(world1, act, world1.reset(k_reset), (jax.random.split(k_noise, steps), jnp.arange(steps)))
        obs, clean, kicked = out.aux
        return obs, clean, out.info["success"][:, 0], kicked

    return jax.jit(jax.vmap(episode))


def collect_demonstrations(world1, key, num_episodes: int, steps: int = 80,
                           config: PickCubeExpertConfig = PickCubeExpertConfig(), batch: int = 32):
    """Closed-loop expert episodes on ``world1`` (a chunk_len=1 world of the TRAINING setting).

    Returns numpy obs float32[E, T, D], clean actions float32[E, T, 4], success bool[E, T] and
    kicked bool[E, T] (noise was added to the executed action of that step). Batches of ``batch``
    episodes are one vmapped rollout (the bridge spreads each step over its workers).
    """
    if world1.chunk_len != 1:
        raise ValueError(f"world1 must have chunk_len 1 (one expert decision per step), got {world1.chunk_len}")
    if not isinstance(config.noise_every, int) or config.noise_every < 1:
        raise ValueError(f"config.noise_every: expected an int >= 1, got {config.noise_every!r}")
    run = _rollout(world1, config, steps)
    keys = jax.random.split(key, num_episodes)
    outs = [run(keys[i:i + batch]) for i in range(0, num_episodes, batch)]
    obs, act, succ, kicked = (np.concatenate([np.asarray(o[j]) for o in outs]) for j in range(4))
    return obs, act, succ, kicked


def chunk_examples(obs: np.ndarray, actions: np.ndarray, chunk_len: int, kicked: np.ndarray | None = None):
    """Training examples: obs_t float32[S, D] and the next ``chunk_len`` clean actions float32[S, K, 4]
    for every step t with a full chunk ahead (S = E * (T - K + 1)).

    With ``kicked`` (bool[E, T]), only the steps t whose window t .. t+K-2 has no kick are kept: their
    labels are exactly the expert's K-step plan from obs_t (a kick at t+K-1 only moves the state
    after the chunk)."""
    E, T = obs.shape[:2]
    idx = np.arange(T - chunk_len + 1)
    chunks = np.stack([actions[:, idx + k] for k in range(chunk_len)], axis=2)  # [E, T-K+1, K, 4]
    x = obs[:, idx]
    if kicked is not None:
        clean = ~np.stack([kicked[:, idx + k] for k in range(chunk_len - 1)], axis=2).any(axis=2)  # [E, T-K+1]
        return x[clean], chunks[clean]
    return x.reshape(-1, obs.shape[-1]), chunks.reshape(-1, chunk_len, actions.shape[-1])
