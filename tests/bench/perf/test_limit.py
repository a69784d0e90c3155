"""The rungs of ``bench.perf.limit`` are psmc's own code: the resampling rung is ``power_smc`` before its
genealogy (the same ESS, ancestors, evidence and weights for the same key), the weights rung never
resamples, and the limit proposes at every chunk's exponent with psmc's sampler."""
import jax
import numpy as np
import pytest

import psmc
from bench.perf import limit
from psmc import smc
from tests.helpers.tabular_problems import random_problem

PROBLEM = random_problem(5, 3, 2, 2)
CFG = psmc.PowerSMCConfig(num_particles=16, horizon=5, alpha=2.5, ramp_chunks=3, resample_every=1, ess_threshold=0.9)


def _run(rung, config=CFG, key=jax.random.key(2)):
    return limit.jit_rung(rung)(key, PROBLEM.policy, PROBLEM.world, PROBLEM.state0, config)


def test_the_resampling_rung_is_power_smc_before_its_genealogy():
    out = jax.jit(psmc.power_smc)(jax.random.key(2), PROBLEM.policy, PROBLEM.world, PROBLEM.state0, CFG)
    final, infos = _run("resampling")
    assert bool(np.any(infos.resampled))  # ess_threshold 0.9 at every chunk: the resampling branch runs
    np.testing.assert_array_equal(infos.ess, out.ess)
    np.testing.assert_array_equal(infos.ancestors, out.ancestors)
    np.testing.assert_array_equal(smc.backtrack_plans(infos.tokens, infos.ancestors), out.tokens)
    np.testing.assert_array_equal(smc.normalize(final.log_weights), out.log_weights)
    np.testing.assert_array_equal(final.log_evidence, out.log_evidence)


def test_the_weights_rung_never_resamples_and_the_limit_proposes_with_psmc():
    _, infos = _run("weights")
    assert not bool(np.any(infos.resampled))
    np.testing.assert_array_equal(infos.ancestors, np.broadcast_to(np.arange(CFG.num_particles), infos.ancestors.shape))
    tokens, _ = _run("limit")
    _, _, total = _run("log_q")
    assert tokens.shape == infos.tokens.shape and total.shape == (CFG.num_particles,)
    assert bool(np.all(np.isfinite(total))) and bool(np.any(total != 0.0))
    # the first chunk of the limit is propose_chunk at a_0 with the scan's first key
    k0 = jax.random.split(jax.random.key(2), CFG.horizon)[0]
    a0 = psmc.schedule.chunk_exponents(CFG.alpha, CFG.horizon, CFG.ramp_chunks)[0]
    first = smc.propose_chunk(k0, PROBLEM.policy, PROBLEM.world, smc.broadcast_state(PROBLEM.state0, 16), a0, None)[0]
    np.testing.assert_array_equal(tokens[0], first)


def test_an_unknown_rung_is_refused_by_name():
    with pytest.raises(ValueError, match="rung must be one of"):
        limit.jit_rung("genealogy")
