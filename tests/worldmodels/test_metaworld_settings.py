"""The Meta-World benchmark settings, from their physical descriptions (worldmodels.metaworld.sim):
positions outside the training ranges, another robot start, the mid-episode reposition fired inside
``step`` from the state's script (its target from the chunk's key: the same key the same move, another
key another), a heavy object, a slippery object."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from worldmodels.metaworld import sim as mw
from tests.helpers.metaworld_sims import shared_sim, shared_world
from worldmodels.metaworld.world import bits_to_sim

pytestmark = pytest.mark.metaworld
SEEDS = range(8)


def _attr(sim, rec, name):
    f = next(f for f in sim.layout.py_attrs if f.name == name)
    return rec["sim"][0, f.start:f.stop - 1].reshape(f.shape)


def _model(sim, rec, name):
    L = sim.layout
    f = next(f for f in L.model_fields if f.name == name)
    return rec["sim"][0, L.mj_size + f.start:L.mj_size + f.stop].reshape(f.shape)


def test_training_positions_lie_in_the_mt1_ranges_and_unseen_ones_outside():
    sim = shared_sim("pick-place-v3")
    lo, hi = sim.env._random_reset_space.low, sim.env._random_reset_space.high
    for seed in SEEDS:
        tr = sim.reset(seed, "training")
        v = np.concatenate([_attr(sim, tr, "obj_init_pos"), _attr(sim, tr, "_target_pos")])
        assert np.all((v >= lo - 1e-9) & (v <= hi + 1e-9))
        ood = sim.reset(seed, "unseen_position")
        obj, goal = _attr(sim, ood, "obj_init_pos"), _attr(sim, ood, "_target_pos")
        for x, a, b in ((obj, lo[:3], hi[:3]), (goal, lo[3:], hi[3:])):
            w = b - a
            assert not np.all((x >= a) & (x <= b)), f"seed {seed}: {x} inside the training box"
            assert np.all((x >= a - mw.OOD_MARGIN * w - 1e-9) & (x <= b + mw.OOD_MARGIN * w + 1e-9))
        # the object really is there (physics), and the observation shows the goal
        assert np.allclose(ood["obs"][0, 4:6], obj[:2], atol=1e-3)
        assert np.allclose(ood["obs"][0, 36:39], goal, atol=1e-6)


def test_unseen_robot_init_moves_the_hand_start():
    sim = shared_sim("pick-place-v3")
    base = sim.reset(0, "training")["obs"][0, :3]
    moved = [np.linalg.norm(sim.reset(s, "unseen_robot_init")["obs"][0, :3] - base) for s in SEEDS]
    assert min(moved) > 0.005 and max(moved) < 0.2  # cm-scale shifts of the start, within the workspace


def test_heavy_and_slippery_objects_change_mass_and_friction_only_there():
    sim = shared_sim("pick-place-v3")
    b, g = sim.main_body, sim._main_geoms
    tr, hv, sl = (sim.reset(1, s) for s in ("training", "heavy_object", "slippery_object"))
    assert _model(sim, hv, "body_mass")[b] == mw.HEAVY_FACTOR * _model(sim, tr, "body_mass")[b]
    others = np.arange(len(_model(sim, tr, "body_mass"))) != b
    assert np.array_equal(_model(sim, hv, "body_mass")[others], _model(sim, tr, "body_mass")[others])
    assert np.all(_model(sim, sl, "geom_friction")[g, 0] == mw.SLIPPERY_FRICTION)
    assert np.all(_model(sim, sl, "geom_priority")[g] > _model(sim, sl, "geom_priority").min())
    # the next training episode is pristine again (the model fields are restored at every reset)
    again = sim.reset(1, "training")
    assert np.array_equal(again["sim"], tr["sim"])


def test_mid_episode_reposition_fires_inside_step_from_the_script():
    world = shared_world("pick-place-v3").with_setting("mid_episode_reposition")
    s0 = world.reset(jax.random.key(3))
    assert float(s0.script[0]) == mw.REPOSITION_STEP
    step = jax.jit(world.step)
    hold = jnp.zeros((8, 4))
    s1, _ = step(s0, hold, jax.random.key(0))           # steps 0-7: no event
    assert np.allclose(s1.obs[4:6], s0.obs[4:6], atol=2e-3)
    a, _ = step(s1, hold, jax.random.key(1))            # steps 8-15: the object moves before step 12
    b, _ = step(s1, hold, jax.random.key(1))
    c, _ = step(s1, hold, jax.random.key(2))
    jump = np.linalg.norm(np.asarray(a.obs[4:6] - s1.obs[4:6]))
    assert jump >= mw.REPOSITION_MIN_DIST - 2e-3
    assert np.array_equal(np.asarray(a.sim), np.asarray(b.sim))      # the key decides the target ...
    assert not np.allclose(np.asarray(a.obs[4:6]), np.asarray(c.obs[4:6]), atol=1e-3)  # ... another key, another one
    d, _ = step(a, hold, jax.random.key(5))             # steps 16-23: no second event
    assert np.linalg.norm(np.asarray(d.obs[4:6] - a.obs[4:6])) < 0.01
    # a training episode from the same key has no event at all
    t0 = world.with_setting("training").reset(jax.random.key(3))
    assert float(t0.script[0]) == -1.0
    assert bits_to_sim(np.asarray(s0.sim)).shape == (world.layout.size,)
