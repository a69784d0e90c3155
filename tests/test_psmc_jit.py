"""Jitted and un-jitted paths agree, repeated calls do not retrace, vmap over runs works."""
import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np

import psmc
from tabular_problems import random_problem

PROBLEM = random_problem(1, 3, 2, 2)
CFG = psmc.PowerSMCConfig(num_particles=16, horizon=4, alpha=2.5, ramp_chunks=2, resample_every=1)
MH = psmc.MHConfig(horizon=3, block_size=2, num_steps=5)


def test_jit_and_eager_give_the_same_tokens():
    key = jax.random.PRNGKey(0)
    args = (PROBLEM.policy, PROBLEM.world, PROBLEM.state0)
    eager, jitted = psmc.power_smc(key, *args, CFG), jax.jit(psmc.power_smc)(key, *args, CFG)
    np.testing.assert_array_equal(eager.tokens, jitted.tokens)
    np.testing.assert_array_equal(eager.ancestors, jitted.ancestors)
    np.testing.assert_allclose(eager.log_weights, jitted.log_weights, rtol=1e-5, atol=1e-5)
    static = jax.jit(psmc.power_smc, static_argnames="config")(key, *args, config=CFG)
    np.testing.assert_array_equal(static.tokens, jitted.tokens)
    np.testing.assert_array_equal(psmc.mh_plan(key, *args, MH).tokens, jax.jit(psmc.mh_plan)(key, *args, MH).tokens)
    obs = PROBLEM.world.observe(PROBLEM.state0)
    np.testing.assert_array_equal(psmc.sample_chunk(key, PROBLEM.policy, obs, 0.6),
                                  jax.jit(psmc.sample_chunk)(key, PROBLEM.policy, obs, 0.6))


def test_new_policy_weights_and_alpha_do_not_retrace():
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def plan(key, policy, config):
        return psmc.power_smc(key, policy, PROBLEM.world, PROBLEM.state0, config)

    for i, alpha in enumerate([2.5, 1.5, 4.0]):
        policy = PROBLEM.policy._replace(table=PROBLEM.policy.table * (1.0 + i))
        plan(jax.random.PRNGKey(i), policy, dataclasses.replace(CFG, alpha=alpha, ess_threshold=0.3 + 0.1 * i))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def mh(key, policy, config):
        return psmc.mh_plan(key, policy, PROBLEM.world, PROBLEM.state0, config)

    for i, alpha in enumerate([2.5, 4.0]):
        policy = PROBLEM.policy._replace(table=PROBLEM.policy.table + i)
        mh(jax.random.PRNGKey(i), policy, dataclasses.replace(MH, alpha=alpha, temperature=0.5 + 0.1 * i))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def decode(key, policy, temperature):
        return psmc.sample_chunk(key, policy, jnp.int32(0), temperature)

    for t in (0.6, 0.4, 0.25, 0.0):
        decode(jax.random.PRNGKey(0), PROBLEM.policy, t)


def test_vmap_over_keys_states_policies_and_alpha():
    keys = jax.random.split(jax.random.PRNGKey(3), 5)
    over_keys = jax.jit(jax.vmap(lambda k: psmc.power_smc(k, PROBLEM.policy, PROBLEM.world, PROBLEM.state0, CFG)))(keys)
    assert over_keys.tokens.shape == (5, 16, 4, 2) and over_keys.log_evidence.shape == (5,)
    # vmapped run i equals the single run with key i.
    single = jax.jit(psmc.power_smc)(keys[2], PROBLEM.policy, PROBLEM.world, PROBLEM.state0, CFG)
    np.testing.assert_array_equal(over_keys.tokens[2], single.tokens)
    states = jnp.array([0, 1, 2], jnp.int32)
    over_states = jax.jit(jax.vmap(lambda s: psmc.power_smc(keys[0], PROBLEM.policy, PROBLEM.world, s, CFG)))(states)
    assert over_states.tokens.shape == (3, 16, 4, 2)
    tables = jnp.stack([PROBLEM.policy.table, -PROBLEM.policy.table])
    over_policies = jax.jit(jax.vmap(lambda t: psmc.power_smc(keys[0], PROBLEM.policy._replace(table=t), PROBLEM.world,
                                                      PROBLEM.state0, CFG)))(tables)
    assert over_policies.tokens.shape == (2, 16, 4, 2)
    over_alpha = jax.jit(jax.vmap(lambda a: psmc.power_smc(keys[0], PROBLEM.policy, PROBLEM.world, PROBLEM.state0,
                                                   dataclasses.replace(CFG, alpha=a))))(jnp.array([1.0, 2.5]))
    np.testing.assert_allclose(over_alpha.exponents[0], 1.0)  # alpha = 1: every stage exponent is 1
    assert over_alpha.exponents.shape == (2, 4)
