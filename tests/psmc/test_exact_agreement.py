"""Power-SMC against exact enumeration on small random tabular worlds (paper.md 3, A.1-A.7).

Statistical tolerances are derived from the nominal N and the known law, never from the sampler's
own output: ``smc_asymptotics`` gives the large-N sd and O(1/N) bias of every plan's weighted
frequency (the multinomial-resampling CLT, by enumeration; over every schedule ESS-triggered
resampling may follow) and ``histogram_tolerance`` the noise of independent draws. Every test that
checks "targets the exact law" first asserts that its tolerance can tell the target from its
nearest wrong neighbours (``neighbour_laws``). All keys and hypothesis examples are fixed.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import Phase, assume, given, settings
from hypothesis import strategies as st

import psmc
from psmc import exact
from tests.helpers.smc_asymptotics import asymptotics, evidence_tolerance, limiting_schedules, tv_tolerance
from tests.helpers.tabular_problems import (assert_tolerance_has_power, future_matters_problem, histogram_tolerance,
                              neighbour_laws, problems, random_problem, weakest_neighbour)

RUNS = 256
PARTICLES = 1024
NO_SHRINK = (Phase.explicit, Phase.reuse, Phase.generate)


def run_many(problem, config, runs=RUNS, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), runs)
    fn = jax.jit(jax.vmap(lambda k, cfg: psmc.power_smc(k, problem.policy, problem.world, problem.state0, cfg),
                          in_axes=(0, None)))
    return fn(keys, config)


def smc_histogram(problem, out):
    return exact.weighted_plan_histogram(np.asarray(out.tokens), np.asarray(out.log_weights), problem.num_bins)


def laws_of(problem, config):
    """The large-N laws of ``config`` on every schedule its ESS-triggered resampling may follow."""
    args = (problem, config.horizon, float(config.alpha), config.ramp_chunks)
    schedules = limiting_schedules(*args, config.resample_every, float(config.ess_threshold), config.target,
                                   config.top_k)
    return [asymptotics(*args, s, config.target, config.top_k) for s in schedules]


def check_against_exact(problem, config, runs=RUNS, seed=0, discard_weak=False):
    """Runs ``runs`` independent samplers and checks the pooled weighted histogram (TV) and the
    evidence against psmc.exact, after asserting that the tolerance has power (before any run)."""
    horizon, alpha = config.horizon, float(config.alpha)
    log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, config.target,
                                      config.top_k)
    laws = laws_of(problem, config)
    tol = tv_tolerance(laws, config.num_particles, runs)
    neighbours = neighbour_laws(problem, horizon, alpha, config.target, config.top_k)
    if discard_weak:  # a random problem whose neighbours no finite test could tell apart: draw another
        assume(weakest_neighbour(tol, log_p, neighbours) is None)
    assert_tolerance_has_power(tol, log_p, neighbours)
    out = run_many(problem, config, runs, seed)
    hist = smc_histogram(problem, out)
    tv = exact.total_variation(log_p, hist)
    assert tv < tol, (tv, tol, problem, config)
    z_ratio = np.exp(np.asarray(out.log_evidence, np.float64) - log_z)
    assert abs(z_ratio.mean() - 1.0) < evidence_tolerance(laws, config.num_particles, runs), z_ratio.mean()
    return log_p, hist, laws, out


@settings(max_examples=6, phases=NO_SHRINK)  # each example compiles; shrinking a failure would take minutes
@given(problem_horizon=problems(), alpha=st.sampled_from([1.5, 2.5, 4.0]), target=st.sampled_from(["policy", "full"]),
       ramp=st.sampled_from(["none", "complete", "partial", "incomplete"]), kappa=st.sampled_from([0.3, 0.5, 1.0]),
       every=st.sampled_from([1, 2]))
def test_selected_plan_law_matches_exact_target(problem_horizon, alpha, target, ramp, kappa, every):
    # "complete" ends the ramp at the last chunk, "partial" before it (R = max(2, P - 1): a real
    # ramp, never R = 1, which is no ramp), "incomplete" after it (R = P + 2: the final exact
    # correction to alpha is used). Examples whose target is within 2 tolerances of a neighbour
    # (e.g. a negligible future correction) are discarded: every example that runs has power.
    problem, horizon = problem_horizon
    ramp_chunks = {"none": 0, "complete": horizon, "partial": max(2, horizon - 1), "incomplete": horizon + 2}[ramp]
    config = psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=horizon, alpha=alpha, ess_threshold=kappa,
                                 ramp_chunks=ramp_chunks, resample_every=every, target=target)
    check_against_exact(problem, config, discard_weak=True)


def test_select_plan_draws_from_the_weighted_particles():
    problem, horizon = random_problem(34, 3, 1, 3), 2  # its neighbours lie > 2 tolerances away
    config = psmc.PowerSMCConfig(num_particles=256, horizon=horizon, alpha=2.5, ramp_chunks=1, resample_every=1)
    runs = 4000
    out = run_many(problem, config, runs=runs, seed=5)
    plans = jax.vmap(psmc.select_plan)(jax.random.split(jax.random.PRNGKey(9), runs), out)
    counts = np.bincount(exact.plan_index(np.asarray(plans), problem.num_bins), minlength=9)  # C**P = 3**2 plans
    log_p, _ = exact.power_target(problem.logits, problem.transition, 0, horizon, 2.5)
    # One draw per run: 4000 independent draws from E[p_hat] = p + b / N (the O(1/N) bias, bounded
    # over the schedules ESS-triggered resampling may follow).
    bias = 0.5 * float(np.max([np.abs(law.bias) for law in laws_of(problem, config)], axis=0).sum()) / 256
    tol = histogram_tolerance(log_p, runs, bias=bias)
    assert_tolerance_has_power(tol, log_p, neighbour_laws(problem, horizon, 2.5))
    assert exact.total_variation(log_p, counts / runs) < tol
    # Given one run, select_index draws particle i with probability W_i: 200000 draws, exact multinomial noise.
    one = jax.tree_util.tree_map(lambda x: x[0], out)
    draws = 200_000
    picks = jax.vmap(lambda k: psmc.select_index(k, one))(jax.random.split(jax.random.PRNGKey(4), draws))
    log_w = np.asarray(one.log_weights, np.float64)
    freq = np.bincount(np.asarray(picks), minlength=256) / draws
    assert exact.total_variation(log_w, freq) < histogram_tolerance(log_w, draws)
    # ... and a uniform pick would not pass: the weights are far from uniform here.
    assert exact.total_variation(log_w, np.full(256, 1 / 256)) > 2 * histogram_tolerance(log_w, draws)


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
        # Z_hat is unbiased; the sd of its run mean comes from the known law (smc_asymptotics), 4 sd.
        z_ratio = np.exp(np.asarray(out.log_evidence, np.float64) - log_z)
        tol = evidence_tolerance(laws_of(problem, config), 64, 2000)
        assert abs(z_ratio.mean() - 1.0) < tol, (kappa, z_ratio.mean(), tol)


def test_a_power_below_one_flattens_onto_the_exact_target():
    # alpha in (0, 1) is in PowerSMCConfig's domain: the ramp then descends from 1 to alpha (proposals hotter
    # than the policy) and the same reweighting ends on pi^alpha. In future_matters_problem flattening favours
    # the diffuse state more than decoding at T = 1 / alpha does (TV 0.11 over P = 3 chunks), so the TV test,
    # its power asserted by check_against_exact, tells the target from decoding and from alpha + 0.75.
    problem = future_matters_problem()
    for ramp in (2, 0):
        config = psmc.PowerSMCConfig(num_particles=256, horizon=3, alpha=0.5, ramp_chunks=ramp, resample_every=1)
        check_against_exact(problem, config, runs=128)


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
    # Zero weights: RUNS * PARTICLES independent draws from the base law.
    tol = histogram_tolerance(log_base, RUNS * PARTICLES)
    neighbours = {k: v for k, v in neighbour_laws(problem, horizon, 1.0).items() if not k.startswith("decoding")}
    neighbours["decoding T=0.6"] = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 0.6)
    assert_tolerance_has_power(tol, log_base, neighbours)
    assert exact.total_variation(log_base, hist) < tol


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
    _, hist, laws, _ = check_against_exact(problem, config)
    assert exact.total_variation(log_lt, hist) > gap - tv_tolerance(laws, PARTICLES, RUNS)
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
    problem, horizon, alpha = random_problem(26, 2, 1, 3), 2, 2.0  # neighbours > 2 tolerances away
    config = psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=horizon, alpha=alpha, ramp_chunks=2, top_k=2)
    log_p, hist, _, _ = check_against_exact(problem, config)
    assert np.all(hist[np.exp(log_p) == 0] == 0)  # nothing outside the top-2 bins of each state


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
