"""``psmc.smc.init`` / ``step`` / ``stage``: Power-SMC one chunk at a time (BlackJAX's init / step).

Stepping by hand from ``init`` (a Python loop of jitted ``step`` calls, one compile for every chunk)
gives what ``power_smc`` gives (its scan of the same ``step``): the same tokens, ancestors and resampling
decisions bit for bit, and the same weights, evidence and exponents to float32 rounding (1e-6, as the pinned
outputs: XLA compiles a standalone ``step`` and the scan's body into differently fused programs, whose float32
sums may round differently; seen on an AMD EPYC with AVX-512, 2026-12-24: one weight in five off by one ulp, at
XLA's default flags and the suite's; a wrong exponent or weight formula moves them by far more). The adaptive
schedule goes through the same ``step``; its own tests are in test_adaptive_schedule.py.
"""
import chex
import jax
import numpy as np

import psmc
from psmc import smc
from tests.helpers.tabular_problems import random_problem

PROBLEM = random_problem(5, 3, 2, 2)
CFG = psmc.PowerSMCConfig(num_particles=32, horizon=5, alpha=2.5, ramp_chunks=3, resample_every=1, ess_threshold=0.7)


def test_a_loop_of_steps_from_init_is_power_smc():
    config = CFG
    key = jax.random.PRNGKey(3)
    out = jax.jit(psmc.power_smc)(key, PROBLEM.policy, PROBLEM.world, PROBLEM.state0, config)

    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)  # the chunk index is traced: one program for every chunk
    def one_chunk(k, state, m):
        return smc.step(k, state, PROBLEM.policy, PROBLEM.world, smc.stage(config, m))

    state, infos = smc.init(PROBLEM.state0, config), []
    for m, k in enumerate(jax.random.split(key, config.horizon)):
        state, info = one_chunk(k, state, m)
        infos.append(info)
    stacked = jax.tree_util.tree_map(lambda *x: np.stack(x), *infos)
    np.testing.assert_array_equal(smc.backtrack_plans(stacked.tokens, stacked.ancestors), out.tokens)
    np.testing.assert_array_equal(stacked.ancestors, out.ancestors)
    np.testing.assert_array_equal(stacked.resampled, out.resampled)
    float32_rounding = dict(rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(smc.normalize(state.log_weights), out.log_weights, **float32_rounding)
    np.testing.assert_allclose(state.log_evidence, out.log_evidence, **float32_rounding)
    np.testing.assert_allclose(stacked.exponent, out.exponents, **float32_rounding)
    assert stacked.resampled.any() and not stacked.resampled.all()  # the loop went through both branches
