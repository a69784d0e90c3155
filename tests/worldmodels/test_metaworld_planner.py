"""A Power-SMC plan imagined in the Meta-World clone (pool, a batch of particles) and then executed in
the environment (another simulator instance, one particle) ends bit for bit where it was imagined,
in every episode tried, including a mid-episode reposition whose random target the clone carries.
The policy is the multi-task chunk head with random weights (what is planned does not matter here,
only that imagination and execution agree)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from policies.metaworld_policy import random_chunk_policy
from worldmodels.clone import ClonableWorld
from tests.helpers.metaworld_sims import shared_world

pytestmark = [pytest.mark.metaworld, pytest.mark.xdist_group("metaworld_pool")]  # one worker: one shared pool


def test_executed_plan_ends_where_it_was_imagined():
    onehot = (1.0, 0.0, 0.0)
    imagine = ClonableWorld(shared_world("pick-place-v3", "pool", 2).with_setting("mid_episode_reposition",
                                                                                  instruction=onehot))
    real = ClonableWorld(shared_world("pick-place-v3").with_setting("mid_episode_reposition", instruction=onehot))
    policy = random_chunk_policy(3, seed=0)
    config = psmc.PowerSMCConfig(num_particles=8, horizon=2, alpha=2.5, ramp_chunks=1, resample_every=1)
    plan = jax.jit(lambda k, s: psmc.power_smc(k, policy, imagine, s, config))
    execute = jax.jit(lambda s, t: real.step(s, policy.decode(t)))
    for episode in range(2):
        s0 = jax.jit(real.reset)(jax.random.key(episode))
        out = plan(jax.random.key(100 + episode), s0)
        for i in (int(jnp.argmax(out.log_weights)), 0):
            s = s0
            for m in range(config.horizon):
                s, _ = execute(s, out.tokens[i, m])
            want = jax.tree.map(lambda x: x[i], out.final_states)
            assert np.array_equal(np.asarray(s.inner.sim), np.asarray(want.inner.sim)), (episode, i)
            assert np.array_equal(np.asarray(s.inner.obs), np.asarray(want.inner.obs))
            assert np.array_equal(np.asarray(s.rng), np.asarray(want.rng))
        # the comparison can fail: another particle's plan (other tokens) ends elsewhere
        j = next(j for j in range(config.num_particles)
                 if not np.array_equal(np.asarray(out.tokens[j]), np.asarray(out.tokens[i])))
        assert not np.array_equal(np.asarray(out.final_states.inner.sim[j]), np.asarray(s.inner.sim))
        # the reposition happened inside the plan (step 12 < 16 steps): the object moved in reality too
        assert np.linalg.norm(np.asarray(s.inner.obs[4:6] - s0.inner.obs[4:6])) > 0.02
