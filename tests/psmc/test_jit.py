"""Jitted and un-jitted paths agree, repeated calls do not retrace, vmap over runs works."""
import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np

import psmc
from tests.helpers.tabular_problems import random_problem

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
    def adaptive_plan(key, config):
        return psmc.power_smc(key, PROBLEM.policy, PROBLEM.world, PROBLEM.state0, config)

    adaptive = dataclasses.replace(CFG, schedule="adaptive")
    for i, (alpha, target) in enumerate([(2.5, 0.5), (1.5, 0.9), (4.0, 0.2)]):
        adaptive_plan(jax.random.PRNGKey(i), dataclasses.replace(adaptive, alpha=alpha, adaptive_ess=target))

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


def assert_same_run(batched, i, single):
    """Row i of a vmapped SMCOutput equals the single call: tokens/ancestors/flags exactly, numbers to float32."""
    row = jax.tree_util.tree_map(lambda x: x[i], batched)
    for field in ("tokens", "ancestors", "resampled", "degenerate", "final_states"):
        np.testing.assert_array_equal(getattr(row, field), getattr(single, field), err_msg=field)
    for field in ("log_weights", "log_evidence", "ess", "incremental_log_weights", "log_evidence_increments",
                  "exponents"):
        np.testing.assert_allclose(getattr(row, field), getattr(single, field), rtol=1e-5, atol=1e-5, err_msg=field)


def test_vmap_over_keys_states_policies_and_alpha_equals_the_loop_of_single_calls():
    # One vmap over all four at once (one compile): row i must equal the single call with key i,
    # state i, policy table i and alpha i, so broadcasting any one of them from row 0 fails.
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    states = jnp.array([0, 1, 2, 0], jnp.int32)
    tables = jnp.stack([PROBLEM.policy.table, -PROBLEM.policy.table, 2.0 * PROBLEM.policy.table,
                        PROBLEM.policy.table + 1.0])
    alphas = [1.0, 2.5, 4.0, 1.5]

    def run(k, s, t, a):
        return psmc.power_smc(k, PROBLEM.policy._replace(table=t), PROBLEM.world, s, dataclasses.replace(CFG, alpha=a))

    batched = jax.jit(jax.vmap(run))(keys, states, tables, jnp.array(alphas))
    single = jax.jit(run)
    for i in range(4):
        assert_same_run(batched, i, single(keys[i], states[i], tables[i], alphas[i]))
    # each argument matters: changing it alone changes the run
    base = single(keys[1], states[1], tables[1], alphas[1])
    for changed in (single(keys[0], states[1], tables[1], alphas[1]), single(keys[1], states[2], tables[1], alphas[1]),
                    single(keys[1], states[1], tables[0], alphas[1]), single(keys[1], states[1], tables[1], alphas[2])):
        assert not np.allclose(changed.log_weights, base.log_weights) or not np.array_equal(changed.tokens, base.tokens)
    np.testing.assert_allclose(batched.exponents[0], 1.0)  # alpha = 1: every stage exponent is 1
    np.testing.assert_allclose(batched.incremental_log_weights[0], 0.0, atol=1e-5)  # proposal = target


def test_mh_and_decoding_vmap_equal_the_loop_of_single_calls():
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    states = jnp.array([0, 1, 2], jnp.int32)
    alphas = [1.0, 2.5, 4.0]

    def run(k, s, a):
        return psmc.mh_plan(k, PROBLEM.policy, PROBLEM.world, s, dataclasses.replace(MH, alpha=a))

    many = jax.jit(jax.vmap(run))(keys, states, jnp.array(alphas))
    for i in range(3):
        one = jax.jit(run)(keys[i], states[i], alphas[i])
        np.testing.assert_array_equal(many.tokens[i], one.tokens)
        np.testing.assert_allclose(many.acceptance_rate[i], one.acceptance_rate, rtol=1e-6)
        np.testing.assert_allclose(many.log_q[i], one.log_q, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(many.final_state[i], one.final_state)
    temps = jnp.array([0.0, 0.25, 1.0])
    chunks = jax.jit(jax.vmap(lambda k, s, t: psmc.sample_chunk(k, PROBLEM.policy, s, t)))(keys, states, temps)
    for i in range(3):
        np.testing.assert_array_equal(chunks[i], jax.jit(psmc.sample_chunk)(keys[i], PROBLEM.policy, states[i],
                                                                            temps[i]))
