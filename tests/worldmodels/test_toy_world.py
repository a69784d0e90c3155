"""The toy pick-and-place world: dynamics rules, log densities, settings' shifts, jit/vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from worldmodels import toy
from worldmodels.toy import AXES, OBS_DIM, OBS_LAYOUT, SETTINGS, make_world


@jax.jit
def _resets(world, keys):
    return jax.vmap(world.reset)(keys)


# Module-level jitted entry points taking the world as a traced argument: every setting shares one
# compilation per function (the world's leaves have the same shapes in all settings). Single
# resets/steps run as row 0 of the batched calls (row 0 uses exactly the given key), so the test
# module compiles each function for one batch size only.
N_RESETS, N_KEYS = 400, 4000


def _padded(key, n):
    return jnp.concatenate([key[None], jax.random.split(key, n - 1)])


def _reset1(world, key):
    return jax.tree.map(lambda x: x[0], _resets(world, _padded(key, N_RESETS)))


_observe = jax.jit(lambda world, state: world.observe(state))
_clean = jax.jit(lambda world, state: world.clean_observation(state))
_chunks = jax.jit(lambda world, states, actions, keys: jax.vmap(world.step)(states, actions, keys))


def _step1(world, state, action, key):
    return jax.tree.map(lambda x: x[0], _step_once_many(world, state, action, _padded(key, N_KEYS)))


@jax.jit
def _step_once_many(world, state, action, keys):
    """The same state and action stepped once under many keys."""
    return jax.vmap(lambda k: world.step_once(state, action, k))(keys)


def _state(world, **kw):
    """A training-setting state with the given fields replaced."""
    s = _reset1(world, jax.random.PRNGKey(0))
    return s._replace(**{k: jnp.asarray(v, getattr(s, k).dtype) for k, v in kw.items()})


def _keys(n, seed=0):
    return jax.random.split(jax.random.PRNGKey(seed), n)


def _grasp_point(world, s, slot=0):
    return s.obj_pos[slot] + world.grasp_offset[s.obj_id[slot]]


def test_settings_names_and_axes():
    assert list(SETTINGS)[0] == "training" and len(SETTINGS) == 16
    assert [len(AXES[a]) for a in ("training", "vision", "semantic", "execution")] == [1, 5, 7, 3]
    assert sorted(sum(AXES.values(), [])) == sorted(SETTINGS)
    with pytest.raises(ValueError, match="setting"):
        make_world("no_such_setting")
    with pytest.raises(ValueError, match="physics"):
        make_world("training", gravity=9.8)
    for key in (0, jax.random.split(jax.random.PRNGKey(0), 2)):  # a gym-style seed; a batch of keys unvmapped
        with pytest.raises(ValueError, match="key must be one PRNG key"):
            make_world("training").reset(key)


def test_step_jit_vmap_shapes_and_chunk_equals_steps():
    world = make_world("training")
    states = jax.tree.map(lambda x: x[:6], _resets(world, _keys(N_RESETS)))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (6, 8, 3), minval=-1, maxval=1)
    keys = _keys(6, 2)
    new, info = _chunks(world, states, actions, keys)
    assert info["success"].shape == (6, 8) and info["success"].dtype == bool
    assert info["log_prob"].shape == (6,) and np.all(np.isfinite(info["log_prob"]))
    assert np.all(np.asarray(new.t) == 8)
    obs = _observe(world, jax.tree.map(lambda x: x[0], new))
    assert obs.shape == (OBS_DIM,) and np.all(np.isfinite(obs))
    # a chunk is 8 step_once calls with the chunk key split 8 ways
    s0 = jax.tree.map(lambda x: x[0], states)
    s1 = jax.tree.map(lambda x: x[0], new)
    info1 = jax.tree.map(lambda x: x[0], info)
    s, lp = s0, 0.0
    for a, k in zip(actions[0], jax.random.split(keys[0], 8)):
        s, ok, l = _step1(world, s, a, k)
        lp += l
    np.testing.assert_allclose(s.gripper, s1.gripper, atol=1e-6)
    np.testing.assert_allclose(lp, info1["log_prob"], rtol=1e-5)
    assert bool(ok) == bool(info1["success"][-1])
    with pytest.raises(ValueError, match="actions"):
        world.step(s0, jnp.zeros((4, 3)), keys[0])


def _motion_log_density(world, before, after, action):
    """float64[n]: log N(eps; 0, I) / sigma^2 of the motion noise recovered from the realised move."""
    sigma = float(world.sigma_motion)
    a = np.clip(np.asarray(action, np.float64), -1, 1)
    eps = (np.asarray(after, np.float64) - np.asarray(before, np.float64) - float(world.v_max) * a[:2]) / sigma
    return np.sum(-0.5 * eps**2 - 0.5 * np.log(2 * np.pi) - np.log(sigma), axis=-1)


# float32 positions: eps is recovered to ~1e-7 / sigma; the Gaussian term is then exact to ~1e-3.
LOG_PROB_ATOL = 2e-3


def test_motion_log_prob_is_gaussian_density_of_realised_noise():
    world = make_world("training")
    s = _state(world, gripper=[0.0, 0.0])  # far from everything, open: motion only
    a = jnp.array([0.3, -0.2, -1.0])
    new, _, lp = _step_once_many(world, s, a, _keys(N_KEYS, 3))
    expected = _motion_log_density(world, s.gripper, new.gripper, a)
    np.testing.assert_allclose(np.asarray(lp, np.float64), expected, atol=LOG_PROB_ATOL)


def test_grasp_log_prob_is_the_bernoulli_of_the_realised_outcome():
    # p = p_max exp(-d^2 / (2 sigma_g^2)), d from the post-motion gripper to the grasp point of the
    # nearest present object (computed here in numpy from the states): log p if grasped, log(1 - p)
    # if not. Several distances, so that the exp term matters (a missing term is off by >= 0.03).
    world = make_world("training")
    s = _reset1(world, jax.random.PRNGKey(4))
    close = jnp.array([0.0, 0.0, 1.0])
    p_max, sg = float(world.grasp_p_max), float(world.grasp_sigma)
    rates = []
    for offset in (0.0, 0.02, 0.04):
        at = s._replace(gripper=_grasp_point(world, s) + jnp.array([offset, 0.0]))
        new, _, lp = _step_once_many(world, at, close, _keys(N_KEYS, 5))
        g = np.asarray(new.gripper, np.float64)
        point = np.asarray(s.obj_pos[0] + world.grasp_offset[s.obj_id[0]], np.float64)
        p = p_max * np.exp(-np.sum((g - point) ** 2, axis=-1) / (2 * sg**2))
        got = np.asarray(new.held) == 0
        expected = _motion_log_density(world, at.gripper, new.gripper, close) + np.where(got, np.log(p), np.log1p(-p))
        np.testing.assert_allclose(np.asarray(lp, np.float64), expected, atol=LOG_PROB_ATOL)
        rates.append(got.mean())
        # Bernoulli(p): 4000 keys, 4 SE (SE <= 0.008)
        assert abs(got.mean() - p.mean()) < 4 * np.sqrt(p.mean() * (1 - p.mean()) / N_KEYS) + 1e-3
    assert rates[0] > rates[1] > rates[2] > 0.05  # the distance term is exercised


def test_slip_log_prob_is_the_bernoulli_of_the_realised_outcome():
    world = make_world("training", slip_base=0.01, slip_speed=0.2)
    s = _reset1(world, jax.random.PRNGKey(8))
    carried = s._replace(gripper=jnp.array([-0.3, 0.0]), held=jnp.int32(0), closed=jnp.array(True))
    for a in ([1.0, 0.0, 1.0], [0.5, -0.5, 1.0], [0.0, 0.0, 1.0]):
        a = jnp.array(a)
        new, _, lp = _step_once_many(world, carried, a, _keys(N_KEYS, 9))
        p = 0.01 + 0.2 * float(a[0] ** 2 + a[1] ** 2)
        slipped = np.asarray(new.held) == -1
        expected = _motion_log_density(world, carried.gripper, new.gripper, a) + np.where(slipped, np.log(p),
                                                                                          np.log1p(-p))
        np.testing.assert_allclose(np.asarray(lp, np.float64), expected, atol=LOG_PROB_ATOL)
        assert abs(slipped.mean() - p) < 4 * np.sqrt(p * (1 - p) / N_KEYS)  # 4 SE
    # opening releases without a slip draw: no Bernoulli term at all
    release = jnp.array([0.2, 0.1, -1.0])
    new, _, lp = _step_once_many(world, carried, release, _keys(N_KEYS, 10))
    assert np.all(np.asarray(new.held) == -1)
    np.testing.assert_allclose(np.asarray(lp, np.float64),
                               _motion_log_density(world, carried.gripper, new.gripper, release), atol=LOG_PROB_ATOL)


def test_reposition_log_prob_is_the_uniform_density_once():
    # the target jumps uniformly into the training object rectangle at t == 5: density 1 / area
    world = make_world("mid_episode_reposition")
    s = _reset1(world, jax.random.PRNGKey(31))._replace(gripper=jnp.array([0.5, 0.8]))  # parked, away from objects
    park = jnp.array([0.0, 0.0, -1.0])
    area = 4.0 * toy.OBJ_HALF[0] * toy.OBJ_HALF[1]
    for t, extra in ((4, 0.0), (5, -np.log(area)), (6, 0.0)):
        at = s._replace(t=jnp.int32(t))
        new, _, lp = _step_once_many(world, at, park, _keys(64, 40 + t))
        expected = _motion_log_density(world, at.gripper, new.gripper, park) + extra
        np.testing.assert_allclose(np.asarray(lp, np.float64), expected, atol=LOG_PROB_ATOL, err_msg=f"t={t}")


def test_grasp_is_stochastic_near_the_grasp_point_and_impossible_far_away():
    world = make_world("training", sigma_motion=1e-4, grasp_p_max=0.8)
    s = _reset1(world, jax.random.PRNGKey(4))
    n = N_KEYS
    at = s._replace(gripper=_grasp_point(world, s))
    new, _, _ = _step_once_many(world, at, jnp.array([0.0, 0.0, 1.0]), _keys(n, 5))
    rate = float(np.mean(np.asarray(new.held) == 0))
    # Bernoulli(0.8): SE = sqrt(.8 * .2 / 4000) = 0.0063; 4 SE tolerance
    assert abs(rate - 0.8) < 4 * 0.0063
    # far away: never
    far = s._replace(gripper=_grasp_point(world, s) + jnp.array([0.0, 0.3]))
    new, _, _ = _step_once_many(world, far, jnp.array([0.0, 0.0, 1.0]), _keys(N_KEYS, 6))
    assert np.all(np.asarray(new.held) == -1) and np.all(np.asarray(new.closed))
    # an already-closed gripper does not attempt a grasp (only closing does)
    closed = at._replace(closed=jnp.array(True))
    new, _, _ = _step_once_many(world, closed, jnp.array([0.0, 0.0, 1.0]), _keys(N_KEYS, 7))
    assert np.all(np.asarray(new.held) == -1)


def test_carried_object_follows_gripper_and_slips_more_when_fast():
    world = make_world("training", slip_base=0.0, slip_speed=0.2)
    s = _reset1(world, jax.random.PRNGKey(8))
    s = s._replace(gripper=jnp.array([-0.3, 0.0]), held=jnp.int32(0), closed=jnp.array(True))
    n = N_KEYS
    new, _, _ = _step_once_many(world, s, jnp.array([1.0, 0.0, 1.0]), _keys(n, 9))
    slipped = np.asarray(new.held) == -1
    # p_slip = 0.2 * |(1, 0)|^2 = 0.2; SE = sqrt(.2 * .8 / 4000) = 0.0063; 4 SE
    assert abs(slipped.mean() - 0.2) < 4 * 0.0063
    kept = ~slipped
    off = world.grasp_offset[s.obj_id[0]]
    np.testing.assert_allclose(np.asarray(new.obj_pos[kept, 0]), np.asarray(new.gripper[kept] - off), atol=1e-6)
    # standing still with slip_base = 0: never slips
    new, _, _ = _step_once_many(world, s, jnp.array([0.0, 0.0, 1.0]), _keys(N_KEYS, 10))
    assert np.all(np.asarray(new.held) == 0)


def test_release_over_receptacle_rests_in_it_and_success_is_transient():
    world = make_world("training", sigma_motion=1e-4, grasp_p_max=1.0)
    s = _reset1(world, jax.random.PRNGKey(11))
    off = world.grasp_offset[s.obj_id[0]]
    rec = s.rec_pos[0]
    # carried to 0.05 from the receptacle centre (inside radius 0.08), then released
    g = rec + jnp.array([0.05, 0.0]) + off
    carrying = s._replace(gripper=g, held=jnp.int32(0), closed=jnp.array(True), obj_pos=s.obj_pos.at[0].set(g - off))
    rel, ok, _ = _step1(world, carrying, jnp.array([0.0, 0.0, -1.0]), jax.random.PRNGKey(12))
    assert int(rel.held) == -1 and bool(ok)
    np.testing.assert_allclose(rel.obj_pos[0], rec + jnp.array([0.025, 0.0]), atol=1e-3)  # settled half-way
    # still open and still: success persists
    s2, ok2, _ = _step1(world, rel, jnp.array([0.0, 0.0, -1.0]), jax.random.PRNGKey(13))
    assert bool(ok2)
    # picked up again (p_max = 1 at the grasp point): success is lost
    at = s2._replace(gripper=_grasp_point(world, s2))
    s3, ok3, _ = _step1(world, at, jnp.array([0.0, 0.0, 1.0]), jax.random.PRNGKey(14))
    assert int(s3.held) == 0 and not bool(ok3)
    # released away from the receptacle: rests where it is, no success
    away = carrying._replace(gripper=rec + jnp.array([0.0, 0.3]) + off,
                             obj_pos=carrying.obj_pos.at[0].set(rec + jnp.array([0.0, 0.3])))
    s4, ok4, _ = _step1(world, away, jnp.array([0.0, 0.0, -1.0]), jax.random.PRNGKey(15))
    assert not bool(ok4)
    np.testing.assert_allclose(s4.obj_pos[0], rec + jnp.array([0.0, 0.3]), atol=1e-3)
    # a closed, empty gripper sweeping through the resting object knocks it out
    start = s2.obj_pos[0]
    sweep = s2._replace(gripper=start - jnp.array([0.03, 0.0]), closed=jnp.array(True))
    for i in range(4):  # each step sweeps 0.1, more than push_radius: the segment test still catches it
        sweep, ok_i, _ = _step1(world, sweep, jnp.array([1.0, 0.0, 1.0]), jax.random.PRNGKey(20 + i))
        assert not bool(ok_i)
    assert float(sweep.obj_pos[0, 0] - start[0]) > 0.35 and int(sweep.held) == -1
    # an open gripper passes over it without moving it
    hover = s2._replace(gripper=start - jnp.array([0.03, 0.0]))
    hover, ok_h, _ = _step1(world, hover, jnp.array([1.0, 0.0, -1.0]), jax.random.PRNGKey(30))
    assert bool(ok_h)
    np.testing.assert_allclose(hover.obj_pos[0], start, atol=1e-6)


def test_reposition_happens_at_step_5_only_in_its_setting():
    for name, moves in (("mid_episode_reposition", True), ("training", False)):
        world = make_world(name)
        s = _reset1(world, jax.random.PRNGKey(30))
        positions = [np.asarray(s.obj_pos[s.target_obj])]
        for t in range(10):  # gripper parked (zero motion, open): only the reposition can move it
            s, _, _ = _step1(world, s, jnp.array([0.0, 0.0, -1.0]), jax.random.PRNGKey(40 + t))
            positions.append(np.asarray(s.obj_pos[s.target_obj]))
        moved = [not np.allclose(positions[i], positions[i + 1]) for i in range(10)]
        # step index 5 is the 6th low-level step: executed when t == 5
        assert moved == [moves and i == 5 for i in range(10)], (name, moved)
        if moves:
            p = positions[6]
            assert abs(p[0] - toy.OBJ_CENTRE[0]) <= toy.OBJ_HALF[0] and abs(p[1]) <= toy.OBJ_HALF[1]


def _many(name, n=N_RESETS):
    world = make_world(name)
    return world, jax.tree.map(np.asarray, _resets(world, _keys(n, 50)))


def test_semantic_and_vision_pools_are_what_they_say():
    _, tr = _many("training")
    assert np.all(tr.obj_id[:, 0] < 16) and np.all(tr.rec_id[:, 0] == 0)
    assert np.all(tr.table_id < 16) and np.all(tr.phrase_id < 16)
    assert np.all(tr.obj_present[:, 1] == 0) and np.all(tr.rec_present[:, 1] == 0)
    assert np.all(tr.target_obj == 0) and np.all(tr.target_rec == 0) and not tr.closed.any()
    assert len(np.unique(tr.obj_id[:, 0])) == 16 and len(np.unique(tr.table_id)) == 16
    _, s = _many("unseen_table")
    assert set(np.unique(s.table_id)) == set(range(16, 21))
    _, s = _many("unseen_objects")
    assert set(np.unique(s.obj_id[:, 0])) == set(range(16, 25))
    _, s = _many("unseen_receptacles")
    assert np.all((s.rec_id[:, 0] >= 1) & (s.rec_id[:, 0] < 17)) and np.all(s.rec_present[:, 1] == 0)
    _, s = _many("unseen_instruction")
    assert np.all((s.phrase_id >= 16) & (s.phrase_id < 32))
    for name, lo, hi in (("multi_object_seen", 0, 16), ("multi_object_unseen", 16, 25)):
        _, s = _many(name)
        assert np.all(s.obj_present) and np.all((s.obj_id >= lo) & (s.obj_id < hi))
        assert np.all(s.obj_id[:, 0] != s.obj_id[:, 1])
        assert 0.35 < s.target_obj.mean() < 0.65  # target slot random: Binomial(400, .5) SE 0.025
        assert np.all(np.linalg.norm(s.obj_pos[:, 0] - s.obj_pos[:, 1], axis=-1) >= toy.MIN_OBJECT_SEPARATION - 1e-6)
    _, s = _many("distractive_receptacle")
    assert np.all(s.rec_present) and np.all(s.target_rec == 0) and np.all(s.rec_id[:, 0] == 0)
    assert np.all((s.rec_id[:, 1] >= 1) & (s.rec_id[:, 1] < 17))
    _, s = _many("multi_receptacle_unseen")
    assert np.all(s.rec_present) and np.all((s.rec_id >= 1) & (s.rec_id < 17))
    assert np.all(s.rec_id[:, 0] != s.rec_id[:, 1]) and 0.35 < s.target_rec.mean() < 0.65
    assert np.all(np.linalg.norm(s.rec_pos[:, 0] - s.rec_pos[:, 1], axis=-1) >= toy.MIN_RECEPTACLE_SEPARATION - 1e-6)


def test_execution_placements_and_init_are_what_they_say():
    def inside(p, centre, half, scale=1.0):
        return np.all(np.abs(p - np.asarray(centre)) <= np.asarray(half) * scale + 1e-6, axis=-1)

    _, tr = _many("training")
    assert np.all(inside(tr.obj_pos[:, 0], toy.OBJ_CENTRE, toy.OBJ_HALF))
    assert np.all(inside(tr.rec_pos[:, 0], toy.REC_CENTRE, toy.REC_HALF))
    assert np.all(np.abs(tr.gripper - np.asarray(toy.HOME)) <= toy.HOME_HALF + 1e-6)
    _, s = _many("unseen_position")
    for pos, c, h in ((s.obj_pos[:, 0], toy.OBJ_CENTRE, toy.OBJ_HALF), (s.rec_pos[:, 0], toy.REC_CENTRE, toy.REC_HALF)):
        assert np.all(inside(pos, c, h, 1.5)) and not np.any(inside(pos, c, h))
    _, s = _many("unseen_robot_init")
    assert np.mean(np.abs(s.gripper - np.asarray(toy.HOME)).max(-1) > toy.HOME_HALF) > 0.9
    assert 0.35 < s.closed.mean() < 0.65


def test_observation_corruptions_are_what_they_say():
    # training (and every non-vision setting): observe is the clean feature vector
    world = make_world("training")
    s = _reset1(world, jax.random.PRNGKey(60))
    np.testing.assert_array_equal(_observe(world, s), _clean(world, s))
    for name, lam in (("dynamic_texture_weak", 0.3), ("dynamic_texture_strong", 0.5)):
        world = make_world(name)
        s = _reset1(world, jax.random.PRNGKey(61))
        seen = set()
        for t in range(6):
            st = s._replace(t=jnp.int32(t))
            x, c = np.asarray(_observe(world, st)), np.asarray(_clean(world, st))
            sl = OBS_LAYOUT["obj0_appearance"]
            mask = np.ones(OBS_DIM, bool)
            mask[sl] = False
            np.testing.assert_array_equal(x[mask], c[mask])  # only the present object's appearance changes
            tex = (x[sl] - (1 - lam) * c[sl]) / lam
            k = int(np.argmin(np.linalg.norm(np.asarray(world.textures) - tex, axis=-1)))
            np.testing.assert_allclose(tex, world.textures[k], atol=1e-4)
            seen.add(k)
        assert len(seen) > 1  # dynamic: the texture changes over time
    for name, lam in (("dynamic_noise_weak", 0.3), ("dynamic_noise_strong", 0.5)):
        world = make_world(name)
        s = _reset1(world, jax.random.PRNGKey(62))
        x, c = np.asarray(_observe(world, s)), np.asarray(_clean(world, s))
        scale = np.asarray(world.perception_scale)
        np.testing.assert_array_equal(x[OBS_LAYOUT["instruction"]], c[OBS_LAYOUT["instruction"]])
        vis = scale > 0
        n = (x - c)[vis] / (lam * scale[vis])
        k = int(np.argmin(np.linalg.norm(np.asarray(world.noise_patterns)[:, vis] - n, axis=-1)))
        np.testing.assert_allclose(n, np.asarray(world.noise_patterns)[k, vis], atol=1e-3)


def test_instruction_names_the_target_pair():
    world = make_world("multi_object_seen")
    s = _reset1(world, jax.random.PRNGKey(70))
    swapped = s._replace(target_obj=1 - s.target_obj)
    sl = OBS_LAYOUT["instruction"]
    assert not np.allclose(_observe(world, s)[sl], _observe(world, swapped)[sl])
    # the same target object/receptacle identities in other slots give the same instruction
    moved = swapped._replace(obj_id=s.obj_id[::-1])
    np.testing.assert_allclose(_observe(world, s)[sl], _observe(world, moved)[sl], atol=1e-6)
