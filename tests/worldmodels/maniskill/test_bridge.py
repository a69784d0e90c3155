"""ManiSkillWorld against the real ManiSkill3 simulator (physx_cpu, physics-only): restores are exact,
controller state and elapsed steps survive a restore, a vmapped chunk is one host call."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest


from worldmodels.maniskill import ManiSkillState, make_world, register_executor, ManiSkillWorld
from worldmodels.maniskill import headless

# ManiSkill's agent calls np.isnan on torch tensors (a NumPy 2 DeprecationWarning inside mani_skill).
pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _actions(seed, shape):
    return jax.random.uniform(jax.random.key(seed), shape, minval=-1.0, maxval=1.0)


@pytest.fixture(scope="module")
def pick_world():
    world = make_world("PickCube-v1", "pd_ee_delta_pos", backend="local")
    yield world
    world.close()


@pytest.mark.parametrize("env_id", ["PickCube-v1", "PushCube-v1", "StackCube-v1"])
def test_restore_then_step_twice_is_bit_identical(env_id, pick_world):
    world = pick_world if env_id == "PickCube-v1" else make_world(env_id, backend="local")
    try:
        s0 = world.reset(jax.random.key(3))
        a = _actions(0, (8, world.layout.act_dim))
        other = _actions(1, (8, world.layout.act_dim))
        key = jax.random.key(0)
        first, info1 = world.step(s0, a, key)
        world.step(first, other, key)  # move the host env somewhere else in between
        second, info2 = world.step(s0, a, key)
        assert _leaves_equal(first, second) and _leaves_equal(info1, info2)
        assert not np.array_equal(first.physics, s0.physics)  # the chunk did move something
        assert int(first.elapsed) == int(s0.elapsed) + 8
        assert first.obs.shape == (world.layout.obs_dim,) and info1["success"].shape == (8,)
    finally:
        if world is not pick_world:
            world.close()


def test_jit_vmap_matches_unbatched_and_is_one_host_call_per_chunk(pick_world):
    calls = []

    class Counting:  # the real local executor, with its calls counted
        def __init__(self, inner):
            self.inner, self.layout = inner, inner.layout

        def step(self, batch, actions):
            calls.append(actions.shape[0])
            return self.inner.step(batch, actions)

    world = ManiSkillWorld(register_executor(Counting(pick_world.executor)), pick_world.layout,
                           pick_world.chunk_len, pick_world.action_noise)
    n, p = 5, 3
    s0 = pick_world.reset(jax.random.key(1))
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), s0)
    acts = _actions(2, (p, n, 8, 4))
    keys = jax.random.split(jax.random.key(0), n)

    def rollout(st, acts):
        def body(s, a):
            s2, info = jax.vmap(world.step)(s, a, keys)
            return s2, info["success"]
        return jax.lax.scan(body, st, acts)

    final, succ = jax.jit(rollout)(states, acts)
    jax.block_until_ready(final)
    assert calls == [n] * p, calls  # ONE host call per chunk for all n particles
    for i in (0, n - 1):  # the same particle stepped alone, un-jitted
        s = s0
        for m in range(p):
            s, _ = pick_world.step(s, acts[m, i], keys[i])
        assert _leaves_equal(s, jax.tree.map(lambda x: x[i], final))
    assert succ.shape == (p, n, 8)


def test_controller_state_and_elapsed_steps_survive_restore():
    world = make_world("PickCube-v1", "pd_ee_target_delta_pos", backend="local")
    try:
        s0 = world.reset(jax.random.key(5))
        assert world.layout.controller_dim == 7  # the arm's target pose (p, q)
        key = jax.random.key(0)
        s1, _ = world.step(s0, _actions(3, (8, 4)), key)
        a = _actions(4, (8, 4))
        s2, _ = world.step(s1, a, key)
        world.step(s0, _actions(5, (8, 4)), key)  # host env: other controller target, elapsed 8
        s2_again, _ = world.step(s1, a, key)
        assert _leaves_equal(s2, s2_again)
        assert int(s1.elapsed) == 8 and int(s2.elapsed) == 16
        # the controller leaf is really used: the same physics with s0's controller target differs
        s_wrong, _ = world.step(s1._replace(controller=s0.controller), a, key)
        assert not np.array_equal(s_wrong.physics, s2.physics)
        # and elapsed steps are restored, not carried over from the host env
        s_e, _ = world.step(s1._replace(elapsed=jnp.int32(40)), a, key)
        assert int(s_e.elapsed) == 48
    finally:
        world.close()


def test_bad_actions_shape_and_keys_are_refused(pick_world):
    for key in (0, jax.random.split(jax.random.key(0), 2)):  # a gym-style seed; a batch of keys unvmapped
        with pytest.raises(ValueError, match="key must be one PRNG key"):
            pick_world.reset(key)
    s0 = pick_world.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="actions must have shape"):
        pick_world.step(s0, jnp.zeros((8, 3)), jax.random.key(0))


@pytest.mark.parametrize("kwargs, message", [({"seed": -1}, r"seed: expected an int in \[0, 2\*\*32 - 1\], got -1"),
                                             ({"seed": 2.0}, "seed: expected an int"),
                                             ({"chunk_len": 0}, "chunk_len must be >= 1"),
                                             ({"action_noise": -0.1}, "action_noise must be finite and >= 0")])
def test_bad_arguments_are_refused_by_name_before_a_simulator_is_built(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_world("PickCube-v1", backend="local", **kwargs)


def test_pool_options_of_another_backend_are_refused_by_name():
    # the local and GPU backends dropped them without a word: make_world(backend="local", setting="x") built a world
    with pytest.raises(TypeError, match=r"make_world\(\) got 'setting': keyword arguments of the 'pool' and 'ray' "
                                        r"backends, not of backend 'local'"):
        make_world("PickCube-v1", backend="local", setting="x")


def test_action_noise_changes_outcome_and_reports_log_prob():
    world = make_world("PickCube-v1", backend="local", action_noise=0.1)
    try:
        s0 = world.reset(jax.random.key(0))
        a = jnp.zeros((8, 4))
        sa, ia = world.step(s0, a, jax.random.key(1))
        sb, ib = world.step(s0, a, jax.random.key(2))
        sc, ic = world.step(s0, a, jax.random.key(1))
        assert _leaves_equal(sa, sc) and not np.array_equal(sa.physics, sb.physics)
        # log N(xi; 0, 0.1^2 I) over 32 entries: finite and equal for equal keys
        assert np.isfinite(ia["log_prob"]) and float(ia["log_prob"]) == float(ic["log_prob"])
    finally:
        world.close()


def test_physics_only_stub_is_scoped_to_state_obs_without_rendering():
    import gymnasium as gym
    import sapien.render

    original = sapien.render.RenderMaterial
    assert not headless.stub_applies("rgb", "none", None)
    assert not headless.stub_applies("state", "gpu", None)
    assert not headless.stub_applies("state", "none", "human")
    if headless.rendering_device_available():
        pytest.skip("a rendering device exists here: the stub never applies")
    assert headless.stub_applies("state", "none", None)
    with headless.physics_only_render_stub("rgb", "none") as applied:
        assert applied is False and sapien.render.RenderMaterial is original
        with pytest.raises(RuntimeError, match="rendering device"):  # ManiSkill's own error
            gym.make("PickCube-v1", obs_mode="rgb", render_backend="none", sim_backend="physx_cpu")
    with headless.physics_only_render_stub("state", "none") as applied:
        assert applied is True and sapien.render.RenderMaterial is headless.PhysicsOnlyRenderMaterialStub
    assert sapien.render.RenderMaterial is original  # restored on exit


def test_state_pytree_layout(pick_world):
    s0 = pick_world.reset(jax.random.key(0))
    assert isinstance(s0, ManiSkillState)
    L = pick_world.layout
    assert s0.physics.shape == (L.physics_dim,) and s0.obs.shape == (L.obs_dim,)
    cube = np.asarray(s0.physics[L.slice_of("cube")])
    assert cube.shape == (13,) and abs(cube[2] - 0.02) < 1e-3  # resting on the table (half size 0.02)


def _grasp(sim, seed):
    """Run the scripted expert from reset(seed) until the fingers hold the cube (is_grasped = 1)."""
    from policies.maniskill_expert import expert_action

    rec = sim.reset(seed)
    for _ in range(40):  # the expert reaches and closes on the cube within ~20 steps
        rec = sim.step_chunk(np.asarray(expert_action(rec["obs"][0]))[None, None])
        if rec["obs"][0, 18] > 0.5:
            return
    raise AssertionError("the expert did not grasp: the test would prove nothing")


def test_reset_and_refresh_observations_do_not_depend_on_the_env_history():
    """``is_grasped`` (obs[18]) comes from the last physics step's contacts. After the scripted expert
    grasps the cube, a reset's or a refresh's observation must still be the one of a fresh env
    (contact-free, ``SimEnv.settle_contacts``), not the stale grasp."""
    from worldmodels.maniskill.env import EnvSpec, SimEnv, refresh_records

    sim = SimEnv(EnvSpec(), seed=0)
    try:
        fresh = sim.reset(3)
        _grasp(sim, 5)
        again = sim.reset(3)
        for k in fresh:
            np.testing.assert_array_equal(again[k], fresh[k])
        assert again["obs"][0, 18] == 0.0
        _grasp(sim, 5)
        boundary = {k: fresh[k] for k in ("physics", "controller", "elapsed", "task")}
        np.testing.assert_array_equal(refresh_records(sim, boundary)["obs"], fresh["obs"])
    finally:
        sim.close()
