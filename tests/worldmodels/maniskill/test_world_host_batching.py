"""The JAX side of ``worldmodels.maniskill.world.ManiSkillWorld`` with a recording stand-in executor
(no simulator, no ManiSkill import): how the particles of a (nested) vmap are flattened into one host
call and their results routed back, and the action-noise log-density, each against a NumPy
computation from what the executor actually received."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from worldmodels.maniskill.env import StateLayout
from worldmodels.maniskill.world import ManiSkillState, ManiSkillWorld, register_executor, release_executor

K, A = 3, 2
LAYOUT = StateLayout(physics_dim=3, controller_fields=(("arm", "target", 2),), task_dim=1, obs_dim=4, act_dim=A,
                     actor_slices=(("cube", 0, 3),), articulation_dofs=())


class Recorder:
    """Records every host call; the next physics is physics + the sum of the executed actions (so a
    result routed to the wrong particle shows), success = executed action[:, 0] > 0 per step."""

    def __init__(self):
        self.calls = []

    def step(self, batch, actions):
        self.calls.append({k: np.array(v) for k, v in batch.items()} | {"actions": np.array(actions)})
        n = actions.shape[0]
        assert all(np.shape(v)[0] == n for v in batch.values())
        physics = batch["physics"] + actions.sum(axis=(1, 2))[:, None]
        return {"physics": physics.astype(np.float32), "controller": batch["controller"].astype(np.float32),
                "elapsed": (batch["elapsed"] + K).astype(np.int32), "task": batch["task"].astype(np.float32),
                "obs": np.concatenate([physics, batch["task"]], axis=1).astype(np.float32),
                "success": actions[:, :, 0] > 0, "reward": actions[:, :, 1].astype(np.float32)}

    def close(self):
        pass


@pytest.fixture
def recorded():
    rec = Recorder()
    handle = register_executor(rec)
    yield rec, handle
    release_executor(handle)


def _states(shape, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.standard_normal(shape + s), jnp.float32)
    return ManiSkillState(physics=f(3), controller=f(2), elapsed=jnp.zeros(shape, jnp.int32), task=f(1), obs=f(4))


def test_nested_vmap_is_one_host_call_in_row_major_order_with_results_routed_back(recorded):
    """Particles in a [2, 3] nested vmap with their own states, actions and keys: ONE host call with
    the 6 particles flattened row-major (state rows and actions as given, plus each particle's own
    noise), and every particle's next state is its own physics + the sum of its executed actions."""
    rec, handle = recorded
    world = ManiSkillWorld(handle, LAYOUT, K, 0.05)
    states = _states((2, 3))
    actions = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (2, 3, K, A)), jnp.float32)
    keys = jax.random.split(jax.random.key(0), 6).reshape(2, 3)
    nxt, info = jax.jit(jax.vmap(jax.vmap(world.step)))(states, actions, keys)
    (call,) = rec.calls
    np.testing.assert_array_equal(call["physics"], np.asarray(states.physics).reshape(6, 3))
    np.testing.assert_array_equal(call["task"], np.asarray(states.task).reshape(6, 1))
    executed = call["actions"].reshape(2, 3, K, A)
    assert np.all(np.abs(executed - np.asarray(actions)) < 0.05 * 6)  # commanded + its own noise
    expected = np.asarray(states.physics) + executed.sum(axis=(2, 3))[..., None]
    np.testing.assert_allclose(np.asarray(nxt.physics), expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(info["success"]), executed[..., 0] > 0)
    assert np.asarray(nxt.elapsed).tolist() == [[K] * 3] * 2


def test_unbatched_leaves_are_broadcast_to_every_particle(recorded):
    """vmap over 4 keys from ONE state with ONE chunk of actions (in_axes None: how a plan's first
    chunk starts from the shared true state) and no noise: the host call gets the state and the chunk
    once per particle (4 equal rows each), and every particle's next physics is the state's physics +
    the chunk's sum."""
    rec, handle = recorded
    world = ManiSkillWorld(handle, LAYOUT, K, 0.0)
    chunk = jnp.asarray([[0.5, -0.25], [0.0, 1.0], [-1.0, 0.75]], jnp.float32)
    state = _states(())
    nxt, info = jax.jit(jax.vmap(world.step, in_axes=(None, None, 0)))(state, chunk, jax.random.split(jax.random.key(1), 4))
    (call,) = rec.calls
    np.testing.assert_array_equal(call["actions"], np.broadcast_to(np.asarray(chunk), (4, K, A)))
    np.testing.assert_array_equal(call["physics"], np.broadcast_to(np.asarray(state.physics), (4, 3)))
    np.testing.assert_array_equal(call["elapsed"], np.zeros(4))
    np.testing.assert_allclose(np.asarray(nxt.physics), np.asarray(state.physics)[None] + float(np.sum(chunk)) * np.ones((4, 1)),
                               rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(info["log_prob"]), np.zeros(4))  # no noise: log_prob is 0


def test_log_prob_is_the_gaussian_density_of_the_executed_noise(recorded):
    """action_noise = 0.1 over 300 particles: xi = executed - commanded (what the host received) has
    std 0.1 (within 0.01: > 5 standard errors 0.1 / sqrt(2 * 1800) of a sample std), and each
    particle's log_prob is sum log N(xi; 0, 0.1^2) over its K x A entries, in NumPy."""
    rec, handle = recorded
    sigma = 0.1
    world = ManiSkillWorld(handle, LAYOUT, K, sigma)
    n = 300
    actions = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (n, K, A)), jnp.float32)
    _, info = jax.jit(jax.vmap(world.step))(_states((n,)), actions, jax.random.split(jax.random.key(2), n))
    (call,) = rec.calls
    xi = call["actions"].astype(np.float64) - np.asarray(actions, np.float64)
    assert abs(xi.std() - sigma) < 0.01 and abs(xi.mean()) < 0.01
    expected = np.sum(-0.5 * (xi / sigma) ** 2 - np.log(sigma) - 0.5 * np.log(2 * np.pi), axis=(1, 2))
    np.testing.assert_allclose(np.asarray(info["log_prob"]), expected, rtol=1e-4, atol=1e-3)
