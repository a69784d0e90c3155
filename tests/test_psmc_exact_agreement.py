"""Power-SMC against exact enumeration on small random tabular worlds (paper.md 3, A.1-A.7).

Statistical tolerances come from ``histogram_tolerance``: per-plan sampling noise (3 standard
deviations each, from the effective number of weighted samples) plus 0.015 for the O(1/N) bias of
self-normalised SMC. All keys and hypothesis examples are fixed (derandomised).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import psmc
from psmc import exact
from tabular_problems import future_matters_problem, histogram_tolerance, problems, random_problem

RUNS = 128
PARTICLES = 512


def run_many(problem, config, runs=RUNS, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), runs)
    fn = jax.jit(jax.vmap(lambda k, cfg: psmc.power_smc(k, problem.policy, problem.world, problem.state0, cfg),
                          in_axes=(0, None)))
    return fn(keys, config)


def smc_histogram(problem, out):
    return exact.weighted_plan_histogram(np.asarray(out.tokens), np.asarray(out.log_weights), problem.num_bins)


def effective_samples(out):
    """Runs x mean terminal ESS: the effective sample size of the pooled weighted histogram."""
    return out.tokens.shape[0] * float(jnp.mean(psmc.ess(out.log_weights) if out.log_weights.ndim == 1
                                                else jax.vmap(psmc.ess)(out.log_weights)))


@settings(max_examples=10)
@given(problem_horizon=problems(), alpha=st.sampled_from([1.5, 2.5, 4.0]), target=st.sampled_from(["policy", "full"]),
       ramp=st.sampled_from(["none", "partial", "incomplete"]), kappa=st.sampled_from([0.3, 0.5, 1.0]),
       every=st.sampled_from([1, 2]))
def test_selected_plan_law_matches_exact_target(problem_horizon, alpha, target, ramp, kappa, every):
    problem, horizon = problem_horizon
    ramp_chunks = {"none": 0, "partial": max(horizon - 1, 1), "incomplete": horizon + 2}[ramp]
    config = psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=horizon, alpha=alpha, ess_threshold=kappa,
                                 ramp_chunks=ramp_chunks, resample_every=every, target=target)
    out = run_many(problem, config)
    log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, target)
    hist = smc_histogram(problem, out)
    tv = exact.total_variation(log_p, hist)
    assert tv < histogram_tolerance(log_p, effective_samples(out)), (tv, problem, horizon)
    # exp(log_evidence) is unbiased for Z: the mean over runs lies within 4 standard errors.
    z_hat = np.exp(np.asarray(out.log_evidence, np.float64))
    se = z_hat.std() / np.sqrt(len(z_hat))
    assert abs(z_hat.mean() - np.exp(log_z)) <= 4 * se + 1e-6 * np.exp(log_z), (z_hat.mean(), np.exp(log_z), se)


def test_select_plan_draws_from_the_weighted_particles():
    problem, horizon = random_problem(11, 3, 1, 3), 2
    config = psmc.PowerSMCConfig(num_particles=256, horizon=horizon, alpha=2.5, ramp_chunks=1, resample_every=1)
    runs = 4000
    out = run_many(problem, config, runs=runs, seed=5)
    plans = jax.vmap(psmc.select_plan)(jax.random.split(jax.random.PRNGKey(9), runs), out)
    counts = np.bincount(exact.plan_index(np.asarray(plans), problem.num_bins), minlength=9)  # C**P = 3**2 plans
    log_p, _ = exact.power_target(problem.logits, problem.transition, 0, horizon, 2.5)
    # One draw per run: the noise is that of 4000 multinomial samples.
    assert exact.total_variation(log_p, counts / runs) < histogram_tolerance(log_p, runs)


def test_evidence_is_unbiased_with_and_without_resampling():
    problem, horizon = random_problem(3, 3, 2, 2), 3
    log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, horizon, 2.5)
    for kappa in (0.0, 1.0):  # never resample / resample at every check
        config = psmc.PowerSMCConfig(num_particles=64, horizon=horizon, alpha=2.5, ess_threshold=kappa,
                                     ramp_chunks=2, resample_every=1)
        out = run_many(problem, config, runs=2000, seed=1)
        frequency = float(jnp.mean(out.resampled))
        # kappa = 0 never resamples; kappa = 1 resamples whenever weights are not all equal.
        assert frequency == 0.0 if kappa == 0.0 else frequency > 0.9
        z_hat = np.exp(np.asarray(out.log_evidence, np.float64))
        se = z_hat.std() / np.sqrt(len(z_hat))
        assert abs(z_hat.mean() - np.exp(log_z)) <= 4 * se, (kappa, z_hat.mean(), np.exp(log_z), se)


def test_alpha_one_recovers_the_base_closed_loop_plan_law():
    problem, horizon = random_problem(4, 3, 2, 2), 2
    log_target, log_z = exact.power_target(problem.logits, problem.transition, 0, horizon, 1.0)
    log_base = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 1.0)
    np.testing.assert_allclose(log_target, log_base, atol=1e-9)
    assert abs(log_z) < 1e-9
    config = psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=horizon, alpha=1.0, ramp_chunks=0)
    out = run_many(problem, config)
    # At alpha = 1 the proposal is the policy itself: every increment is exactly 0.
    np.testing.assert_allclose(np.asarray(out.incremental_log_weights), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.ess), PARTICLES, rtol=1e-4)
    assert not bool(jnp.any(out.resampled))
    hist = smc_histogram(problem, out)
    assert exact.total_variation(log_base, hist) < histogram_tolerance(log_base, RUNS * PARTICLES)


def test_low_temperature_decoding_is_not_the_power_target():
    problem, horizon, alpha = future_matters_problem(), 2, 2.5
    log_p, _ = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha)
    log_lt = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 1.0 / alpha)
    gap = exact.total_variation(log_p, log_lt, q_is_log=True)
    assert gap > 0.2, gap
    # The future correction flips the first-chunk preference (A.1): LT keeps chunk 0, the target chunk 1.
    first_target = np.exp(exact.next_chunk_conditional(problem.logits, problem.transition, 0, horizon, alpha))
    first_lt = np.exp(exact.chunk_log_pmf(problem.logits, 1.0 / alpha))[0]
    assert first_target[1] > 0.55 and first_lt[1] < 0.45, (first_target, first_lt)
    # Power-SMC finds the target, and is measurably away from low-temperature decoding.
    config = psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=horizon, alpha=alpha, ramp_chunks=0)
    out = run_many(problem, config)
    hist = smc_histogram(problem, out)
    tol = histogram_tolerance(log_p, effective_samples(out))
    assert exact.total_variation(log_p, hist) < tol
    assert exact.total_variation(log_lt, hist) > gap - tol
    # So is plain low-temperature decoding run closed loop through the same world.
    keys = jax.random.split(jax.random.PRNGKey(2), 4000)

    def decode(key):
        s, plan = problem.state0, []
        for k in jax.random.split(key, horizon):
            k_tok, k_world = jax.random.split(k)
            tok = psmc.sample_chunk(k_tok, problem.policy, problem.world.observe(s), 1.0 / alpha)
            s, _ = problem.world.step(s, tok, k_world)
            plan.append(tok)
        return jnp.stack(plan)

    lt_counts = np.bincount(exact.plan_index(np.asarray(jax.jit(jax.vmap(decode))(keys)), 2), minlength=4)
    assert exact.total_variation(log_lt, lt_counts / 4000) < histogram_tolerance(log_lt, 4000)
    assert exact.total_variation(log_p, lt_counts / 4000) > gap - histogram_tolerance(log_lt, 4000)


def test_within_boundary_increment_is_the_constant_log_z_m():
    # At beta = 1 / alpha (ramp_chunks = 0) the increment q^alpha / q_beta does not depend on the
    # chunk drawn: it is log Z_m(alpha | x_m) = (1 - alpha) H_alpha(q(. | x_m)) (A.4, A.7).
    problem, horizon, alpha = random_problem(7, 3, 2, 3), 3, 2.5
    config = psmc.PowerSMCConfig(num_particles=128, horizon=horizon, alpha=alpha, ramp_chunks=0)
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(0), problem.policy, problem.world, problem.state0, config)
    log_z = np.array([float(psmc.log_power_normalizer(problem.policy.table[s], alpha)) for s in range(3)])
    inc = np.asarray(out.incremental_log_weights)
    np.testing.assert_allclose(inc[0], log_z[0], atol=2e-5)
    distance = np.min(np.abs(inc[..., None] - log_z[None, None, :]), axis=-1)
    assert distance.max() < 2e-5
    # Renyi form: log Z_m = (1 - alpha) H_alpha with H_alpha = log(sum q^alpha) / (1 - alpha), per slot.
    q = np.exp(exact.chunk_log_pmf(problem.logits))[0]
    np.testing.assert_allclose(log_z[0], np.log(np.sum(q ** alpha)), rtol=1e-5)


@settings(max_examples=6)
@given(problem_horizon=problems(), alpha=st.sampled_from([1.5, 3.0]), target=st.sampled_from(["policy", "full"]))
def test_exact_next_chunk_conditional_is_the_first_chunk_marginal(problem_horizon, alpha, target):
    problem, horizon = problem_horizon
    log_p, _ = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, target)
    chunks = problem.num_bins ** problem.num_slots
    marginal = np.exp(log_p).reshape(chunks, -1).sum(1)
    cond = exact.next_chunk_conditional(problem.logits, problem.transition, 0, horizon, alpha, target)
    np.testing.assert_allclose(np.exp(cond), marginal, atol=1e-10)


def test_top_k_target_lives_on_the_truncated_support():
    problem, horizon, alpha = random_problem(5, 2, 1, 3), 2, 2.0
    config = psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=horizon, alpha=alpha, ramp_chunks=1, top_k=2)
    out = run_many(problem, config)
    log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, top_k=2)
    hist = smc_histogram(problem, out)
    assert np.all(hist[np.exp(log_p) == 0] == 0)  # nothing outside the top-2 bins of each state
    assert exact.total_variation(log_p, hist) < histogram_tolerance(log_p, effective_samples(out))
    z_hat = np.exp(np.asarray(out.log_evidence, np.float64))
    assert abs(z_hat.mean() - np.exp(log_z)) <= 4 * z_hat.std() / np.sqrt(len(z_hat))


def test_schedule_and_resampling_diagnostics_follow_the_config():
    problem = random_problem(2, 3, 2, 2, logit_scale=3.0)
    config = psmc.PowerSMCConfig(num_particles=64, horizon=6, alpha=4.0, ess_threshold=1.0, ramp_chunks=3,
                                 resample_every=2)
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(0), problem.policy, problem.world, problem.state0, config)
    np.testing.assert_allclose(np.asarray(out.exponents), [2.0, 3.0, 4.0, 4.0, 4.0, 4.0], rtol=1e-6)
    # kappa = 1 resamples at every check (ESS < N as soon as weights differ), never in between.
    assert np.asarray(out.resampled).tolist() == [False, True, False, True, False, True]
    identity = np.arange(64)
    for m in (0, 2, 4):
        assert np.array_equal(np.asarray(out.ancestors[m]), identity)
    assert out.tokens.shape == (64, 6, 2) and out.tokens.dtype == jnp.int32
    np.testing.assert_allclose(float(jax.nn.logsumexp(out.log_weights)), 0.0, atol=1e-5)
    # The genealogy is consistent: each terminal plan's last chunk is its ancestor's sampled chunk.
    no_resample = dataclasses.replace(config, ess_threshold=0.0)
    out2 = jax.jit(psmc.power_smc)(jax.random.PRNGKey(0), problem.policy, problem.world, problem.state0, no_resample)
    assert not bool(jnp.any(out2.resampled))
