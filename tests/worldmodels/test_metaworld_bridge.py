"""The Meta-World bridge's contract (real MuJoCo): shapes, Meta-World's own success flag (the
success-only fast path equals evaluate_state's flag), bad input refused by name."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from worldmodels.metaworld import make_world
from worldmodels.metaworld.sim import SUCCESS_ONLY, expert_action, expert_for
from tests.helpers.metaworld_sims import shared_sim, shared_world

pytestmark = pytest.mark.metaworld


def test_reset_observe_step_shapes():
    world = shared_world("pick-place-v3")
    s = jax.jit(world.reset)(jax.random.key(0))
    assert world.observe(s).shape == (39,) and world.observe(s).dtype == jnp.float32
    assert s.sim.dtype == jnp.uint32 and s.sim.shape == (2 * world.layout.size,)
    s2, info = jax.jit(world.step)(s, jnp.zeros((8, 4)), jax.random.key(1))
    assert info["success"].shape == (8,) and info["success"].dtype == jnp.bool_
    assert world.observe(s2).shape == (39,)
    # the goal is visible (MT1): the last 3 entries are the target position, not zeros
    assert np.abs(np.asarray(world.observe(s))[36:]).sum() > 0.1
    # an instruction (the multi-task policy's one-hot) is appended to the observation
    w2 = world.with_setting("training", instruction=(0.0, 1.0, 0.0))
    assert np.array_equal(np.asarray(w2.observe(s))[39:], [0.0, 1.0, 0.0])


@pytest.mark.parametrize("task", ["pick-place-v3", "push-v3", "drawer-open-v3"])
def test_success_only_path_equals_meta_worlds_flag(task):
    """The per-step success criterion the planners use equals Meta-World's evaluate_state flag on a
    DART-noised expert run that reaches success (both values of the flag are seen)."""
    sim = shared_sim(task)  # rewards=True: the full evaluate_state
    rng = np.random.default_rng(0)
    rec = sim.reset(3, "training")
    obs, expert, crit = rec["obs"][0].astype(np.float64), expert_for(task), SUCCESS_ONLY[task]
    flags = []
    for _ in range(150):
        a = np.clip(expert_action(expert, obs) + rng.normal(0, 0.1, 4), -1, 1).astype(np.float32)
        obs, _, _, _, info = sim.env.step(a)
        assert crit(sim.env._last_stable_obs, sim.env) == info["success"]
        flags.append(info["success"])
    assert 0 < sum(flags) < len(flags)


def test_unknown_task_and_setting_are_refused_by_name():
    with pytest.raises(ValueError, match="task: unknown Meta-World v3 task 'pick-place-v2'"):
        make_world("pick-place-v2")
    with pytest.raises(ValueError, match="setting: unknown setting 'moon'"):
        make_world("pick-place-v3", "moon")
    with pytest.raises(ValueError, match="backend"):
        make_world("pick-place-v3", backend="gpu")
    with pytest.raises(ValueError, match="chunk_len"):
        make_world("pick-place-v3", chunk_len=0)
    with pytest.raises(TypeError, match=r"make_world\(\) got 'step_timout': keyword arguments of the 'pool' and 'ray' "
                                        r"backends, not of backend 'local'"):  # dropped without a word before
        make_world("pick-place-v3", step_timout=5.0)
    for steps in (0, 2.5):  # before any simulator is built (a pool would start its workers first)
        with pytest.raises(ValueError, match="episode_steps: expected an int >= 1"):
            make_world("pick-place-v3", backend="pool", episode_steps=steps)
    for seed in (-1, 2**32, True, 1.0):  # numpy's own error for -1 named nothing
        with pytest.raises(ValueError, match=r"seed: expected an int in \[0, 2\*\*32 - 1\]"):
            make_world("pick-place-v3", seed=seed)
    with pytest.raises(ValueError, match="setting: 'mid_episode_reposition' moves a free object"):
        _drawer_reposition()


def _drawer_reposition():
    from worldmodels.metaworld.world import _check_setting

    _check_setting("mid_episode_reposition", shared_sim("drawer-open-v3").layout)


def test_bad_actions_and_keys_are_refused_by_name():
    world = shared_world("pick-place-v3")
    for key in (0, jax.random.split(jax.random.key(0), 2)):  # a gym-style seed; a batch of keys unvmapped
        with pytest.raises(ValueError, match="key must be one PRNG key"):
            world.reset(key)
    for kwargs, message in (({"episode_steps": 0}, "episode_steps: expected an int >= 1"),
                            ({"instruction": "abc"}, "instruction: expected finite numbers"),
                            ({"instruction": (1.0, float("nan"))}, "instruction: expected finite numbers")):
        with pytest.raises(ValueError, match=message):  # a string gave numpy's conversion error; 0 steps ran
            world.with_setting("training", **kwargs)
    s = world.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"actions: expected shape \(chunk_len, 4\)"):
        world.step(s, jnp.zeros((8, 3)), jax.random.key(1))
    with pytest.raises(Exception, match="actions: non-finite"):
        jax.block_until_ready(world.step(s, jnp.full((8, 4), jnp.nan), jax.random.key(1)))
