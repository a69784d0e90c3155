"""The adaptive exponent schedule (``PowerSMCConfig(schedule="adaptive")``, psmc.schedule).

Two kinds of check. The bisection itself, against a brute-force grid on fixed weights: the exponent
it returns keeps the conditional ESS at the target, and a slightly larger one does not. And whole
runs on tabular problems against enumeration: any exponent sequence leaves the final target at
alpha, so the plan law and the evidence are checked against ``psmc.exact`` (TV, with its power
asserted as in test_core_examples.py), and the exponents the runs choose against their large-N limit
(``smc_asymptotics.adaptive_exponents``), which a bisection on the wrong weights misses.

Tolerances. An adaptive schedule is a fixed schedule whose exponents move by O(N^-1/2) from run to
run around their limit; the estimates' asymptotic variance is that of the limiting schedule (Beskos,
Jasra, Kantas & Thiery 2016, Theorem 3.2), and the choice adds an O(1/N) bias to the estimates of the
plan law and to the evidence (which is no longer unbiased). The plan-law tolerance therefore takes the
limiting schedule's law (``smc_asymptotics``) with its bias allowance doubled, and the evidence
allowance is 4 sd of the run mean plus sigma_Z^2 / N (the order of a ratio estimator's bias). The mean
chosen exponent over 256 runs of N = 1024 deviates from its limit by O((256 N)^-1/2) + O(1/N),
~0.002 for unit constants; 0.02 allows constants of ~10, and the test first asserts that the fixed
ramp (the schedule the adaptive one replaces) lies > 2 such tolerances away.
"""
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from psmc import exact
from psmc.schedule import adaptive_next_exponent
from psmc.weights import conditional_ess
from tests.helpers.smc_asymptotics import (adaptive_exponents, asymptotics, exponents, limiting_schedules,
                                           tv_tolerance)
from tests.helpers.tabular_problems import assert_tolerance_has_power, neighbour_laws, random_problem

PARTICLES, RUNS, EXPONENT_TOL = 1024, 256, 0.02


def cess_fraction(log_w, u):
    """CESS / N in float64 over the particles with finite weight."""
    keep = np.isfinite(log_w)
    w = np.exp(log_w[keep] - np.max(log_w[keep]))
    w /= w.sum()
    return np.sum(w * np.exp(u[keep])) ** 2 / np.sum(w * np.exp(2 * u[keep]))


def test_bisection_returns_the_largest_exponent_that_keeps_the_conditional_ess():
    rng = np.random.default_rng(0)
    for case in range(6):  # the un-jitted path on two of them (each bisection step dispatches op by op)
        fn = adaptive_next_exponent if case in (1, 5) else jax.jit(adaptive_next_exponent)
        n = 64
        log_w = rng.normal(size=n) * (0.0 if case == 0 else 1.0)  # case 0: uniform weights (just resampled)
        log_score = rng.normal(size=n) * 3.0 - 10.0
        if case == 5:
            log_w[:8] = -np.inf  # dropped-out particles do not count
        a_now, alpha, frac = 1.0 + 0.2 * case, 4.0, 0.5
        a = float(fn(jnp.asarray(log_w, jnp.float32), jnp.asarray(log_score, jnp.float32), a_now, alpha, frac))

        def cess(x):
            return cess_fraction(log_w, (x - a_now) * log_score)

        assert a_now <= a <= alpha
        assert cess(a) >= frac - 1e-4, (case, a, cess(a))
        if a < alpha:  # the largest: a little more breaks the target
            assert cess(a + 1e-3) < frac, (case, a, cess(a + 1e-3))
    # A reweighting that changes nothing (equal scores) goes straight to alpha.
    flat = adaptive_next_exponent(jnp.zeros(8), jnp.full((8,), -3.0), 1.0, 2.5, 0.99)
    assert float(flat) == 2.5


def test_conditional_ess_is_the_ess_of_the_increments_after_a_resampling_and_ignores_dropped_particles():
    rng = np.random.default_rng(1)
    u = rng.normal(size=32)
    np.testing.assert_allclose(float(conditional_ess(jnp.zeros(32), jnp.asarray(u))), float(psmc.ess(jnp.asarray(u))),
                               rtol=1e-5)
    log_w = rng.normal(size=32)
    np.testing.assert_allclose(float(conditional_ess(jnp.asarray(log_w), jnp.asarray(u))),
                               32 * cess_fraction(log_w, u), rtol=1e-5)
    # equal increments: N whatever the current weights (the reweighting alone loses nothing)
    assert float(conditional_ess(jnp.asarray(log_w), jnp.full((32,), 2.0))) == pytest.approx(32.0, rel=1e-5)
    log_w[:4] = -np.inf
    np.testing.assert_allclose(float(conditional_ess(jnp.asarray(log_w), jnp.asarray(u))),
                               32 * cess_fraction(log_w, u), rtol=1e-5)


class AdaptiveCase(NamedTuple):
    problem: tuple  # random_problem(seed, S, J, B)
    horizon: int
    alpha: float
    adaptive_ess: float
    kappa: float
    resample_every: int
    target: str = "policy"
    corrected_at_end: bool = False  # the limiting schedule is still below alpha after the last chunk

    def config(self) -> psmc.PowerSMCConfig:
        return psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=self.horizon, alpha=self.alpha,
                                   ess_threshold=self.kappa, resample_every=self.resample_every, target=self.target,
                                   schedule="adaptive", adaptive_ess=self.adaptive_ess)


# kappa = 0.999 resamples at every check while the adaptive ramp still runs; kappa = 0 never does.
CASES = {
    "P4-policy-resample-every-chunk": AdaptiveCase((2, 3, 1, 3), 4, 2.5, 0.9, 0.999, 1),
    "P4-policy-no-resampling-final-correction": AdaptiveCase((2, 3, 1, 3), 4, 4.0, 0.9, 0.0, 1, corrected_at_end=True),
    "P3-full-resample-every-2": AdaptiveCase((1, 3, 2, 2), 3, 2.5, 0.8, 0.999, 2, target="full", corrected_at_end=True),
}


@functools.lru_cache(maxsize=None)
def runner(problem_args):
    """One compiled program per problem: the cases that differ only in traced fields (kappa) share it."""
    problem = random_problem(*problem_args)
    return jax.jit(jax.vmap(lambda k, cfg: psmc.power_smc(k, problem.policy, problem.world, problem.state0, cfg),
                            in_axes=(0, None)))


@pytest.mark.parametrize("name", list(CASES))
def test_adaptive_runs_target_the_exact_power_law_with_their_limiting_exponents(name):
    case = CASES[name]
    problem = random_problem(*case.problem)
    limit = adaptive_exponents(problem, case.horizon, case.alpha, case.adaptive_ess, case.target)
    assert limit[1] < case.alpha, "the adaptive ramp should still run after the first chunk"
    assert (limit[-2] < case.alpha) == case.corrected_at_end, limit  # a_{P-1} < alpha: the final correction works
    ramp = exponents(case.alpha, case.horizon, case.horizon)  # the fixed ramp ending at the last chunk
    assert np.max(np.abs(ramp[:-1] - limit[:-1])) > 2 * EXPONENT_TOL, (ramp, limit)
    schedules = limiting_schedules(problem, case.horizon, case.alpha, limit, case.resample_every, case.kappa,
                                   case.target)
    laws = [asymptotics(problem, case.horizon, case.alpha, limit, s, case.target) for s in schedules]
    log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, case.horizon, case.alpha, case.target)
    np.testing.assert_allclose(np.exp(laws[0].log_target), np.exp(log_p), atol=1e-12)
    tol = tv_tolerance(laws, PARTICLES, RUNS) + 0.5 * float(np.max([np.abs(l.bias) for l in laws], 0).sum()) / PARTICLES
    assert_tolerance_has_power(tol, log_p, neighbour_laws(problem, case.horizon, case.alpha, case.target))

    out = runner(case.problem)(jax.random.split(jax.random.PRNGKey(0), RUNS), case.config())
    chosen = np.asarray(out.exponents, np.float64)
    assert np.all(np.diff(chosen, axis=1) >= 0) and np.all(chosen <= case.alpha), "a_m must climb within [1, alpha]"
    np.testing.assert_allclose(chosen.mean(0), limit[:-1], atol=EXPONENT_TOL)
    assert np.any(chosen.std(0) > 0), "the exponents should depend on the particles"
    resampled = np.asarray(out.resampled)
    if case.kappa == 0.0:
        assert not resampled.any()
    else:
        assert resampled[:, 0 if case.resample_every == 1 else 1].all(), "resampling should happen mid-ramp"

    hist = exact.weighted_plan_histogram(np.asarray(out.tokens), np.asarray(out.log_weights), problem.num_bins)
    tv = exact.total_variation(log_p, hist)
    assert tv < tol, (name, tv, tol)
    sigma_z = max(l.sigma_z for l in laws)
    z_tol = 4 * sigma_z / np.sqrt(PARTICLES * RUNS) + sigma_z ** 2 / PARTICLES + 1e-5
    z_ratio = np.exp(np.asarray(out.log_evidence, np.float64) - log_z)
    assert abs(z_ratio.mean() - 1.0) < z_tol, (name, z_ratio.mean(), z_tol)
