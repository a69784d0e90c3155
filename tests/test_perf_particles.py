"""bench/perf_particles.py: Power-SMC as a ``particles`` FeynmanKac model targets what psmc targets.

On a small tabular problem the library's weighted plans and evidence agree with psmc.exact (same
maths), its resampling follows psmc's check schedule, and its plans are whole ancestral paths.
"""
from __future__ import annotations

import jax
import numpy as np

import psmc
from bench import perf_particles as pp
from tests.tabular_problems import histogram_tolerance, random_problem


def test_particles_model_targets_the_exact_power_distribution():
    prob = random_problem(5, num_states=2, num_slots=2, num_bins=2)
    horizon, alpha, runs, n = 3, 2.5, 150, 128
    log_target, log_z = psmc.exact.power_target(prob.logits, prob.transition, 0, horizon, alpha)
    np.random.seed(0)
    plans, weights, evid, flags = [], [], [], []
    for r in range(runs):
        out = pp.particles_power_smc(jax.random.key(r), prob.policy, prob.world, prob.state0, n, horizon, alpha,
                                     ess_threshold=1.0, ramp_chunks=2, resample_every=2)
        plans.append(out["tokens"])
        weights.append(out["log_weights"])
        evid.append(out["log_evidence"])
        flags.append(out["resampled"])
    plans = np.stack(plans)
    assert plans.shape == (runs, n, horizon, 2)
    hist = psmc.exact.weighted_plan_histogram(plans, np.stack(weights), prob.num_bins)
    # Rao-Blackwellised over runs: variance <= that of `runs` single draws; 0.02 for the O(1/N) SNIS bias
    tol = histogram_tolerance(log_target, runs, bias=0.02)
    assert psmc.exact.total_variation(log_target, hist) < tol
    z_hat = np.exp(np.asarray(evid))
    # the library's logLt is the standard SMC evidence estimate: unbiased for Z (4 standard errors)
    assert abs(z_hat.mean() - np.exp(log_z)) < 4 * z_hat.std(ddof=1) / np.sqrt(runs) + 1e-6
    # resampling only where psmc checks (after chunk m + 1 = 2: the library's iteration t = 2)
    flags = np.asarray(flags)
    assert not flags[:, [0, 1]].any() and flags[:, 2].all()  # kappa = 1: every check resamples
