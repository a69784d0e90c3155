"""DAgger rounds on the real simulator (policies.maniskill_dagger): the learner's decoded chunk moves
the episode on, and each chunk boundary is labelled with the expert's exact plan from that state; the
expert's noisy demonstrations (policies.maniskill_expert) record what the expert saw and chose."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest


from policies.maniskill_dagger import dagger_examples, expert_plan, learner_episodes
from policies.maniskill_expert import PickCubeExpertConfig, collect_demonstrations, expert_action
from policies.maniskill_policy import random_chunk_policy
from worldmodels.maniskill import settings as ms

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]

K, STEPS = 4, 8  # two chunks of four steps (the labels' property does not depend on the length)


@pytest.fixture(scope="module")
def world1():
    base = ms.make_base_world(backend="local", chunk_len=1)
    yield ms.SettingWorld(base, "training")
    base.close()


def _step_all(world1, state, actions):
    for a in np.asarray(actions):
        state, _ = world1.step(state, jnp.asarray(a)[None], jax.random.PRNGKey(0))
    return state


def test_learner_moves_the_episode_and_the_expert_labels_each_boundary(world1):
    policy = random_chunk_policy(world1.base.layout.obs_dim, 0, hidden=32, slot_embed=8, chunk_len=K, num_bins=16)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    obs, plan, executed = (np.asarray(a) for a in learner_episodes(world1, policy, STEPS, K)(keys, 0.6))
    assert obs.shape == (2, 2, world1.base.layout.obs_dim) and plan.shape == executed.shape == (2, 2, K, 4)
    for e in range(2):
        s0 = world1.reset(jax.random.split(keys[e])[0])
        np.testing.assert_array_equal(obs[e, 0], np.asarray(world1.observe(s0)))
        # the label: the clean expert stepped from the boundary state (a copy), action by action
        s, want = s0, []
        for _ in range(K):
            want.append(np.asarray(expert_action(world1.observe(s))))
            s, _ = world1.step(s, jnp.asarray(want[-1])[None], jax.random.PRNGKey(0))
        # (jit + vmap fuse the expert's arithmetic differently from eager: equal to within float32 rounding)
        np.testing.assert_allclose(plan[e, 0], np.stack(want), rtol=0, atol=1e-6)
        # the next boundary is where the learner's chunk leads, not the expert's
        s1 = _step_all(world1, s0, executed[e, 0])
        np.testing.assert_array_equal(obs[e, 1], np.asarray(world1.observe(s1)))
        assert not np.array_equal(obs[e, 1], np.asarray(world1.observe(s)))
        np.testing.assert_allclose(plan[e, 1], np.asarray(expert_plan(world1, s1, jax.random.PRNGKey(0), K)),
                                   rtol=0, atol=1e-6)
    x, labels = dagger_examples(world1, policy, jax.random.PRNGKey(3), 2, STEPS, K, 0.6)
    np.testing.assert_array_equal(x, obs.reshape(4, -1))
    np.testing.assert_array_equal(labels, plan.reshape(4, K, 4))


def test_demonstrations_record_the_state_before_each_step_and_the_clean_choice_there(world1):
    key = jax.random.PRNGKey(5)
    config = PickCubeExpertConfig(noise_every=3)
    obs, clean, success, kicked = collect_demonstrations(world1, key, 2, steps=STEPS, config=config, batch=2)
    assert obs.shape == (2, STEPS, world1.base.layout.obs_dim) and clean.shape == (2, STEPS, 4)
    assert success.shape == kicked.shape == (2, STEPS)
    for e, k in enumerate(jax.random.split(key, 2)):
        # the first record is the reset state (observed before the step), every action the expert's choice there
        np.testing.assert_array_equal(obs[e, 0], np.asarray(world1.observe(world1.reset(jax.random.split(k, 3)[0]))))
        want = np.stack([np.asarray(expert_action(jnp.asarray(o), config)) for o in obs[e]])
        np.testing.assert_allclose(clean[e], want, rtol=0, atol=1e-6)  # jit + vmap vs eager: float32 rounding
        # one kick every noise_every steps, at a phase of its own
        assert sorted(np.diff(np.flatnonzero(kicked[e])).tolist()) == [3] * (int(kicked[e].sum()) - 1)
    quiet = collect_demonstrations(world1, key, 2, steps=STEPS, config=dataclasses.replace(config, noise=0.0))
    assert not quiet[3].any()


def test_bad_arguments_are_named(world1):
    policy = random_chunk_policy(world1.base.layout.obs_dim, 0, hidden=8, slot_embed=4, chunk_len=K, num_bins=8)
    with pytest.raises(ValueError, match="temperature"):
        dagger_examples(world1, policy, jax.random.PRNGKey(0), 1, STEPS, K, -1.0)
    with pytest.raises(ValueError, match="chunk_len"):
        dagger_examples(world1, policy, jax.random.PRNGKey(0), 1, STEPS, STEPS + 1, 0.6)
    with pytest.raises(ValueError, match="world1"):
        dagger_examples(dataclasses.replace(world1, base=dataclasses.replace(world1.base, chunk_len=K)), policy,
                        jax.random.PRNGKey(0), 1, STEPS, K, 0.6)
