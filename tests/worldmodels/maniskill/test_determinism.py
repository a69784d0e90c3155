"""Reproducibility of ManiSkill CPU rollouts on the pool's fixed schedule (what the base policy's data
are collected on): the same calls give the same kicked expert episodes, grasps included, bit for bit.
(A step at finger-cube contact also depends on the env's history, so the dynamic schedule does not;
tools/maniskill_determinism.py measures that, docs/maniskill.md "Determinism" reports it.)"""
from __future__ import annotations

import jax
import numpy as np
import pytest


from tools.maniskill_determinism import expert_rollouts, first_difference
from worldmodels.maniskill import settings as ms

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def test_first_difference_names_the_first_differing_step():
    a = np.zeros((3, 5, 2))
    b = a.copy()
    b[1, 3, 0] = 1.0
    b[2, 0, 1] = 1.0
    b[2, 4, 1] = 1.0
    assert first_difference(a, b) == [-1, 3, 0]


def test_fixed_schedule_pool_reproduces_kicked_expert_episodes_through_the_grasp(fixed_schedule_pool):
    world1 = ms.SettingWorld(fixed_schedule_pool, "training")
    key = jax.random.PRNGKey(7)
    a = expert_rollouts(world1, key, 8, 24, 8)
    b = expert_rollouts(world1, key, 8, 24, 8)
    assert (a[:, -1, 18] > 0.5).sum() >= 4  # most episodes grasp within 24 steps (the contact steps are covered)
    assert first_difference(a, b) == [-1] * 8
