"""PickCube benchmark settings on the real simulator: each execution shift is what it says."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest


from worldmodels.maniskill import settings as ms

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def _cube_xy(world, state):
    return np.asarray(state.physics[world.layout.slice_of("cube")][:2])


def test_training_and_unseen_positions(base):
    keys = jax.random.split(jax.random.key(0), 6)
    train = jax.jit(jax.vmap(ms.SettingWorld(base, "training").reset))(keys)
    ood = jax.jit(jax.vmap(ms.SettingWorld(base, "unseen_position").reset))(keys)
    cube, goal = base.layout.slice_of("cube"), base.layout.slice_of("goal_site")
    t_cube = np.asarray(train.physics[:, cube.start:cube.start + 2])
    o_cube = np.asarray(ood.physics[:, cube.start:cube.start + 2])
    o_goal = np.asarray(ood.physics[:, goal.start:goal.start + 2])
    assert np.all(np.abs(t_cube).max(1) <= ms.TRAIN_HALF + 1e-6)
    for xy in (o_cube, o_goal):  # outside the training square, inside the ring
        m = np.abs(xy).max(1)
        assert np.all(m > ms.TRAIN_HALF) and np.all(m <= ms.OOD_HALF + 1e-6)
    # the observation the policy sees was refreshed: obj_pose / goal_pos entries follow the state
    np.testing.assert_allclose(np.asarray(ood.obs[:, 29:31]), o_cube, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ood.obs[:, 26:28]), o_goal, atol=1e-6)


def test_unseen_robot_init_perturbs_the_arm(base):
    key = jax.random.key(3)
    train = ms.SettingWorld(base, "training").reset(key)
    shifted = ms.SettingWorld(base, "unseen_robot_init").reset(key)
    q0 = base.layout.slice_of("panda").start + 13
    dq = np.asarray(shifted.physics[q0:q0 + 9] - train.physics[q0:q0 + 9])
    assert np.all(np.abs(dq[:7]) <= ms.ROBOT_INIT_NOISE + 1e-6) and np.abs(dq[:7]).max() > 0.05
    assert np.all(dq[7:] == 0)  # the gripper is untouched
    np.testing.assert_allclose(np.asarray(shifted.obs[:9]), np.asarray(shifted.physics[q0:q0 + 9]), atol=1e-6)


def test_cube_is_moved_just_before_step_5(base):
    one = ms.SettingWorld(dataclasses.replace(base, chunk_len=1), "mid_episode_reposition")
    s = one.reset(jax.random.key(1))
    xy = [_cube_xy(base, s)]
    for t in range(7):
        s, _ = one.step(s, jnp.zeros((1, 4)), jax.random.key(100 + t))
        xy.append(_cube_xy(base, s))
    xy = np.array(xy)  # xy[t] = cube after t steps
    assert np.abs(xy[1:6] - xy[0]).max() < 1e-3  # still where it was through step 4
    assert np.linalg.norm(xy[6] - xy[5]) >= ms.REPOSITION_MIN_DIST - 1e-3  # moved during step 5
    assert np.abs(xy[6]).max() <= ms.TRAIN_HALF + 1e-3
    # a full chunk of 8 from the same reset moves it too, and later chunks leave it alone
    eight = ms.SettingWorld(base, "mid_episode_reposition")
    s8 = eight.reset(jax.random.key(1))
    s8, _ = eight.step(s8, jnp.zeros((8, 4)), jax.random.key(5))
    assert np.linalg.norm(_cube_xy(base, s8) - xy[0]) >= ms.REPOSITION_MIN_DIST - 1e-3
    s9, _ = eight.step(s8, jnp.zeros((8, 4)), jax.random.key(6))
    assert np.abs(_cube_xy(base, s9) - _cube_xy(base, s8)).max() < 1e-3


def test_a_seed_for_a_key_is_refused_by_name(base):
    with pytest.raises(ValueError, match="key must be one PRNG key"):  # a gym-style reset(0)
        ms.SettingWorld(base, "unseen_position").reset(0)


def test_unknown_setting_is_refused(base):
    with pytest.raises(ValueError, match="setting must be one of"):
        ms.SettingWorld(base, "unseen_table")
