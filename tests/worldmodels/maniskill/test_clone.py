"""The clone setting on the real simulator: the episode's script (the reposition event) and the cube's
physical parameters live in the particle state, so in ``clone`` mode a Power-SMC plan executed in the
environment ends exactly where it ended in imagination, through the mid-episode reposition; in
``resampled`` mode imagination redraws the reposition target."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest


import psmc
from policies.maniskill_policy import random_chunk_policy
from worldmodels.maniskill import settings as ms
from worldmodels.maniskill import task_state
from worldmodels.clone import ClonableWorld, planner_world

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def _policy(base):
    return random_chunk_policy(base.layout.obs_dim, 0, hidden=32, slot_embed=8, num_bins=16)


def _cube_xy(base, physics):
    return np.asarray(physics[..., base.layout.slice_of("cube")][..., :2])


CFG = psmc.PowerSMCConfig(num_particles=4, horizon=2, alpha=2.0, ess_threshold=1.0, ramp_chunks=1,
                          resample_every=1)  # kappa=1: resampling at every check, the paths branch


def _execute(env, policy, state, tokens):
    for m in range(tokens.shape[0]):
        state, _ = env.step(state, policy.decode(tokens[m]), None)
    return state


def test_clone_plan_replays_bit_for_bit_through_the_reposition(base):
    env = ClonableWorld(ms.SettingWorld(base, "mid_episode_reposition"))
    policy = _policy(base)
    s0 = env.reset(jax.random.key(21))
    assert float(s0.inner.task[0]) == ms.REPOSITION_STEP  # the event is part of the state
    model = planner_world(env, "clone")
    out = jax.jit(psmc.power_smc)(jax.random.key(2), policy, model, s0, CFG)
    assert bool(jnp.any(out.resampled))
    moved = np.linalg.norm(_cube_xy(base, out.final_states.inner.physics) - _cube_xy(base, s0.inner.physics), axis=-1)
    assert np.all(moved >= ms.REPOSITION_MIN_DIST - 2e-3)  # every imagined rollout saw the move
    for i in range(CFG.num_particles):
        executed = _execute(env, policy, s0, out.tokens[i])
        imagined = jax.tree.map(lambda x: x[i], out.final_states)
        for got, want in zip(jax.tree.leaves(executed), jax.tree.leaves(imagined)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_resampled_imagination_redraws_the_reposition_target(base):
    env = ClonableWorld(ms.SettingWorld(base, "mid_episode_reposition"))
    policy = _policy(base)
    s0 = env.reset(jax.random.key(21))
    model = planner_world(env, "resampled")
    cfg = dataclasses.replace(CFG, horizon=1, ess_threshold=0.0)  # no resampling: N distinct draws
    out = jax.jit(psmc.power_smc)(jax.random.key(2), policy, model, s0, cfg)
    imagined = _cube_xy(base, out.final_states.inner.physics)  # [N, 2], right after the move
    executed = np.stack([_cube_xy(base, _execute(env, policy, s0, out.tokens[i]).inner.physics)
                         for i in range(cfg.num_particles)])
    assert np.all(np.linalg.norm(imagined - executed, axis=-1) > 1e-3)  # targets redrawn, not the real one
    assert len({tuple(np.round(x, 5)) for x in imagined}) == cfg.num_particles  # one draw per particle
    np.testing.assert_array_equal(out.final_states.rng, np.broadcast_to(s0.rng, out.final_states.rng.shape))


def test_settings_write_their_script_and_physics_into_the_task_state(base):
    key = jax.random.key(4)
    tasks = {s: np.asarray(ms.SettingWorld(base, s).reset(key).task) for s in ms.SETTINGS}
    np.testing.assert_array_equal(tasks["training"], task_state.DEFAULTS)
    assert tasks["mid_episode_reposition"][0] == ms.REPOSITION_STEP
    np.testing.assert_allclose(tasks["heavy_cube"][1], ms.HEAVY_CUBE_MASS, rtol=1e-6)
    np.testing.assert_allclose(tasks["slippery_cube"][2], ms.SLIPPERY_FRICTION, rtol=1e-6)
    with pytest.raises(ValueError, match="make_base_world"):
        from worldmodels.maniskill import ManiSkillWorld
        ms.SettingWorld(ManiSkillWorld(base.handle, base.layout._replace(task_dim=0), 8), "training")


def test_physical_parameters_follow_each_restored_particle(base):
    """The hook sets the cube's mass / friction per particle at every restore: a training particle
    stepped after a heavy or slippery one gives bit for bit what it gives on its own, and the heavy
    cube really is heavier in the live env."""
    import sapien  # here, not at collection: only the simulator group's worker imports SAPIEN

    sim = base.executor.sim
    worlds = {s: ms.SettingWorld(base, s) for s in ("training", "heavy_cube", "slippery_cube")}
    starts = {s: w.reset(jax.random.key(9)) for s, w in worlds.items()}
    actions = jnp.tile(jnp.array([0.3, -0.2, -0.5, 1.0]), (8, 1))
    ref, _ = worlds["training"].step(starts["training"], actions, jax.random.key(0))
    for other in ("heavy_cube", "slippery_cube"):
        worlds[other].step(starts[other], actions, jax.random.key(0))
        if other == "heavy_cube":
            assert abs(sim.env.cube._objs[0].find_component_by_type(
                sapien.physx.PhysxRigidDynamicComponent).mass - ms.HEAVY_CUBE_MASS) < 1e-6
        again, _ = worlds["training"].step(starts["training"], actions, jax.random.key(0))
        for got, want in zip(jax.tree.leaves(again), jax.tree.leaves(ref)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
