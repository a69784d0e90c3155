"""bench/perf/particles.py: Power-SMC as a ``particles`` FeynmanKac model targets what psmc targets.

On a small tabular problem the library's weighted plans and evidence agree with psmc.exact (same
maths), its resampling follows psmc's check schedule, and its plans are whole ancestral paths.
"""
from __future__ import annotations

import jax
import numpy as np

import psmc
from tests.helpers.smc_asymptotics import asymptotics, evidence_tolerance, limiting_schedules, tv_tolerance
from tests.helpers.tabular_problems import assert_tolerance_has_power, neighbour_laws, random_problem


def test_particles_model_targets_the_exact_power_distribution():
    from bench.perf import particles as pp  # imports `particles` (~3 s): only on the worker that runs this test

    prob = random_problem(24, num_states=2, num_slots=1, num_bins=3)  # 27 plans, neighbours far apart
    horizon, alpha, runs, n = 3, 2.5, 150, 128
    log_target, log_z = psmc.exact.power_target(prob.logits, prob.transition, 0, horizon, alpha)
    # Tolerances from the nominal N x runs and the known law (multinomial-resampling CLT: conservative
    # for the library's systematic resampling), with power against the nearest wrong laws.
    laws = [asymptotics(prob, horizon, alpha, 2, s) for s in limiting_schedules(prob, horizon, alpha, 2, 2, 1.0)]
    tol = tv_tolerance(laws, n, runs)
    assert_tolerance_has_power(tol, log_target, neighbour_laws(prob, horizon, alpha))
    np.random.seed(0)
    config = psmc.PowerSMCConfig(num_particles=n, horizon=horizon, alpha=alpha, ess_threshold=1.0, ramp_chunks=2,
                                 resample_every=2)
    plans, weights, evid, flags = [], [], [], []
    for r in range(runs):
        out = pp.particles_power_smc(jax.random.key(r), prob.policy, prob.world, prob.state0, config)
        plans.append(out["tokens"])
        weights.append(out["log_weights"])
        evid.append(out["log_evidence"])
        flags.append(out["resampled"])
    plans = np.stack(plans)
    assert plans.shape == (runs, n, horizon, 1)
    hist = psmc.exact.weighted_plan_histogram(plans, np.stack(weights), prob.num_bins)
    assert psmc.exact.total_variation(log_target, hist) < tol
    # the library's logLt is the standard SMC evidence estimate: unbiased for Z
    z_ratio = np.exp(np.asarray(evid) - log_z)
    assert abs(z_ratio.mean() - 1.0) < evidence_tolerance(laws, n, runs)
    # resampling only where psmc checks (after chunk m + 1 = 2: the library's iteration t = 2)
    flags = np.asarray(flags)
    assert not flags[:, [0, 1]].any() and flags[:, 2].all()  # kappa = 1: every check resamples
