"""A scripted PickCube-v1 expert on state observations (``pd_ee_delta_pos`` control), in JAX.

Observation layout of PickCube-v1 ``obs_mode="state"`` (42 entries, probed from ManiSkill 3.0.1):
qpos[0:9], qvel[9:18], is_grasped[18], tcp_pose[19:26] (p, q), goal_pos[26:29], obj_pose[29:36],
tcp_to_obj[36:39], obj_to_goal[39:42]. Action: (dx, dy, dz) in [-1, 1] (x 0.1 m end-effector
displacement target), gripper in [-1, 1] (-1 closed, +1 open).

The expert is reactive (a function of the current observation only, no memory):
grasped -> carry the cube to the goal (slowing down near it so the arm comes to rest, which success
requires); not grasped -> hover above the cube, descend with the gripper open, close when the
fingertips surround it; fingers closed on nothing -> open again (re-grasp).

Demonstrations (:func:`collect_demonstrations`) run the expert closed loop with DART-style Gaussian
noise on the EXECUTED motion (labels stay the clean expert action), every step, on the training
setting only; each step t gives one example (obs_t, clean expert actions t .. t+K-1).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

QPOS, IS_GRASPED, TCP, GOAL, OBJ = slice(0, 9), 18, slice(19, 22), slice(26, 29), slice(29, 32)


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    gain: float = 1.0          # action = clip(gain * error / 0.1)
    hover: float = 0.05        # approach height above the cube (m)
    xy_tol: float = 0.008      # align within this before descending (m)
    z_tol: float = 0.008       # close the gripper when the tcp is this close to the cube centre (m)
    settle: float = 0.02       # distance to the goal below which the expert slows (m)
    noise: float = 0.3         # DART noise std on executed (dx, dy, dz) in action units


def expert_action(obs: jax.Array, config: ExpertConfig = ExpertConfig()) -> jax.Array:
    """float32[4] clean expert action for a PickCube state observation float32[42]."""
    obs = jnp.asarray(obs, jnp.float32)
    tcp, goal, cube = obs[TCP], obs[GOAL], obs[OBJ]
    grasped = obs[IS_GRASPED] > 0.5
    fingers = obs[7] + obs[8]  # finger opening (m); ~0.08 open
    xy_err = jnp.linalg.norm(cube[:2] - tcp[:2])
    above = cube + jnp.array([0.0, 0.0, config.hover])
    aligned = xy_err < config.xy_tol
    at_cube = aligned & (jnp.abs(tcp[2] - cube[2]) < config.z_tol)
    missed = (~grasped) & (fingers < 0.01)  # closed on nothing: open and retry
    # not grasped: (lift clear if low and far) -> hover above the cube -> align -> descend -> close
    near_xy = xy_err < 0.03
    low = tcp[2] < cube[2] + 0.5 * config.hover
    over_cube = jnp.concatenate([cube[:2], jnp.maximum(tcp[2], cube[2])[None]])
    lift = tcp + jnp.array([0.0, 0.0, 0.03])
    target_free = jnp.where(aligned, cube, jnp.where(near_xy, over_cube, jnp.where(low, lift, above)))
    grip_free = jnp.where(at_cube & ~missed, -1.0, 1.0)
    # grasped: carry to the goal, gently near it
    to_goal = goal - tcp
    dist = jnp.linalg.norm(goal - cube)
    carry_gain = jnp.where(dist < config.settle, 0.5, 1.0)
    move = jnp.where(grasped, carry_gain * to_goal, target_free - tcp)
    move = jnp.where(missed, jnp.array([0.0, 0.0, 0.03]), move)
    grip = jnp.where(grasped, -1.0, grip_free)
    xyz = jnp.clip(config.gain * move / 0.1, -1.0, 1.0)
    return jnp.concatenate([xyz, grip[None]]).astype(jnp.float32)


def _rollout(world1, config: ExpertConfig, steps: int):
    """jit(vmap) closed-loop expert episodes on a chunk_len=1 world: (key[E]) -> obs, clean, success."""

    def episode(key):
        k_reset, k_noise = jax.random.split(key)
        state = world1.reset(k_reset)

        def body(s, k):
            obs = world1.observe(s)
            clean = expert_action(obs, config)
            noisy = clean.at[:3].add(config.noise * jax.random.normal(k, (3,)))
            noisy = jnp.clip(noisy, -1.0, 1.0)
            s2, info = world1.step(s, noisy[None], k)
            return s2, (obs, clean, info["success"][0])

        _, out = jax.lax.scan(body, state, jax.random.split(k_noise, steps))
        return out

    return jax.jit(jax.vmap(episode))


def collect_demonstrations(world1, key, num_episodes: int, steps: int = 80,
                           config: ExpertConfig = ExpertConfig(), batch: int = 32):
    """Closed-loop expert episodes on ``world1`` (a chunk_len=1 world of the TRAINING setting).

    Returns numpy obs float32[E, T, D], clean actions float32[E, T, 4], success bool[E, T]. Batches of
    ``batch`` episodes are one vmapped rollout (the bridge spreads each step over its workers).
    """
    if world1.chunk_len != 1:
        raise ValueError(f"world1 must have chunk_len 1 (one expert decision per step), got {world1.chunk_len}")
    run = _rollout(world1, config, steps)
    keys = jax.random.split(key, num_episodes)
    outs = [run(keys[i:i + batch]) for i in range(0, num_episodes, batch)]
    obs, act, succ = (np.concatenate([np.asarray(o[j]) for o in outs]) for j in range(3))
    return obs, act, succ


def chunk_examples(obs: np.ndarray, actions: np.ndarray, chunk_len: int):
    """Training examples: obs_t float32[S, D] and the next ``chunk_len`` clean actions float32[S, K, 4]
    for every step t with a full chunk ahead (S = E * (T - K + 1))."""
    E, T = obs.shape[:2]
    idx = np.arange(T - chunk_len + 1)
    chunks = np.stack([actions[:, idx + k] for k in range(chunk_len)], axis=2)  # [E, T-K+1, K, 4]
    return obs[:, idx].reshape(-1, obs.shape[-1]), chunks.reshape(-1, chunk_len, actions.shape[-1])
