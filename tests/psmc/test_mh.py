"""Suffix-regeneration MH (Algorithm A2) against its exact finite-move law, and its bookkeeping.

``mh_exact.output_law`` is the exact law of the plan after the configured moves (the MH kernel by
enumeration, with the target checked invariant), so the only noise is that of independent chains
(multinomial, ``histogram_tolerance`` at the nominal chain count) and no convergence slack is needed;
each law test first asserts that its tolerance can tell the law from its nearest wrong neighbours.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from tests.helpers.mh_exact import output_law, stationary_gap
from psmc import exact
from psmc.mh import MHState, log_acceptance_ratio
from tests.helpers.tabular_problems import Problem, assert_tolerance_has_power, histogram_tolerance, neighbour_laws, random_problem

CHAINS = 8000
PROBLEM = random_problem(34, 3, 1, 3)  # neighbours of both targets > 2 tolerances away at 8000 chains


def run_chains(problem, config, chains=CHAINS, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), chains)
    return jax.jit(jax.vmap(lambda k: psmc.mh_plan(k, problem.policy, problem.world, problem.state0, config)))(keys)


def plan_frequencies(problem, tokens):
    num_plans = problem.num_bins ** (problem.num_slots * tokens.shape[1])
    return np.bincount(exact.plan_index(np.asarray(tokens), problem.num_bins), minlength=num_plans) / tokens.shape[0]


@pytest.mark.parametrize("target,block_size,temperature,top_k",
                         [("policy", 3, 0.6, None), ("policy", 1, 1.0, None), ("full", 2, 0.8, None),
                          ("policy", 2, 0.6, 2)])
def test_many_moves_reach_the_exact_target(target, block_size, temperature, top_k):
    problem, horizon, alpha = PROBLEM, 3, 2.5
    config = psmc.MHConfig(horizon=horizon, block_size=block_size, num_steps=60, alpha=alpha,
                           temperature=temperature, target=target, top_k=top_k)
    # The oracle: Appendix B's ratio leaves the target invariant, and after 60 moves per block the
    # exact output law is within 1e-3 of the target (negligible next to the tolerance, ~0.04).
    assert stationary_gap(problem, horizon, alpha, temperature, target, top_k) < 1e-12
    log_p, _ = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, target, top_k)
    law = output_law(problem, horizon, block_size, 60, alpha, temperature, target, top_k)
    assert exact.total_variation(log_p, law, q_is_log=True) < 1e-3
    tol = histogram_tolerance(law, CHAINS)  # independent chains: exact multinomial noise
    assert_tolerance_has_power(tol, law, neighbour_laws(problem, horizon, alpha, target, top_k))
    out = run_chains(problem, config)
    freq = plan_frequencies(problem, out.tokens)
    if top_k is not None:
        assert np.all(freq[np.exp(log_p) == 0] == 0), "a chain left the top-k support"
    assert exact.total_variation(law, freq) < tol
    assert 0.0 < float(out.acceptance_rate.mean()) < 1.0


def test_zero_moves_is_closed_loop_decoding_at_the_proposal_temperature():
    problem, horizon = random_problem(8, 2, 2, 2), 2
    config = psmc.MHConfig(horizon=horizon, block_size=1, num_steps=0, alpha=2.5, temperature=0.7)
    out = run_chains(problem, config)
    log_lt = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 0.7)
    np.testing.assert_allclose(np.exp(output_law(problem, horizon, 1, 0, 2.5, 0.7)), np.exp(log_lt), atol=1e-12)
    tol = histogram_tolerance(log_lt, CHAINS)
    assert_tolerance_has_power(tol, log_lt, {
        f"decoding T={t}": exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, t)
        for t in (0.4, 1.0)})
    assert exact.total_variation(log_lt, plan_frequencies(problem, out.tokens)) < tol
    assert float(out.acceptance_rate.max()) == 0.0


def test_log_ratio_is_appendix_b():
    # Hand-made plans: Delta = alpha * sum dlog q + sum (log q_beta - log q_beta') over the suffix only.
    cur = MHState(jnp.zeros((3, 1), jnp.int32), jnp.array([-1.0, -2.0, -3.0]), jnp.array([-0.5, -1.0, -1.5]),
                  jnp.array([-0.1, -0.2, -0.3]), jnp.zeros(4))
    new = MHState(jnp.zeros((3, 1), jnp.int32), jnp.array([-9.0, -1.0, -1.0]), jnp.array([-9.0, -2.0, -0.5]),
                  jnp.array([-9.0, -0.4, -0.1]), jnp.zeros(4))
    cfg = psmc.MHConfig(horizon=3, block_size=3, alpha=2.0, temperature=0.5)
    delta = float(log_acceptance_ratio(cur, new, 1, 3, cfg))
    expected = 2.0 * ((-1.0 + 2.0) + (-1.0 + 3.0)) + ((-1.0 + 2.0) + (-1.5 + 0.5))
    assert delta == pytest.approx(expected)
    full = psmc.MHConfig(horizon=3, block_size=3, alpha=2.0, temperature=0.5, target="full")
    assert float(log_acceptance_ratio(cur, new, 1, 3, full)) == pytest.approx(expected + 1.0 * ((-0.4 + 0.2) + (-0.1 + 0.3)))
    # beta = 1 and no truncation: Delta reduces to (alpha - 1) sum dlog q (Appendix B, last line).
    same = new._replace(log_q_beta=new.log_q)
    cur1 = cur._replace(log_q_beta=cur.log_q)
    assert float(log_acceptance_ratio(cur1, same, 1, 3, cfg)) == pytest.approx(1.0 * ((-1.0 + 2.0) + (-1.0 + 3.0)))


def test_mh_outputs_are_the_values_of_the_final_plan():
    # A deterministic world (chunk c from state s leads to (s + c + 1) mod 3): the path is fixed by
    # the plan, so log_q and final_state can be recomputed independently (psmc.exact's numpy pmf).
    base = random_problem(9, 3, 2, 2)
    t = np.zeros((3, 4, 3))
    for s in range(3):
        for c in range(4):
            t[s, c, (s + c + 1) % 3] = 1.0
    problem = Problem(base.logits, t)
    config = psmc.MHConfig(horizon=4, block_size=3, num_steps=8)
    out = run_chains(problem, config, chains=64)
    chunk = exact.chunk_index(np.asarray(out.tokens), 2)  # int[64, P]
    log_pmf = exact.chunk_log_pmf(problem.logits)  # float[S, C]
    s = np.zeros(64, int)
    for j in range(4):
        np.testing.assert_allclose(np.asarray(out.log_q[:, j]), log_pmf[s, chunk[:, j]], rtol=1e-5, atol=1e-5)
        s = (s + chunk[:, j] + 1) % 3
    np.testing.assert_array_equal(np.asarray(out.final_state), s)
    assert 0.0 < float(out.acceptance_rate.mean()) < 1.0


def test_top_k_chains_never_leave_the_truncated_support():
    # A near-flat policy (logit scale 0.3): the bin that top-k = 2 removes carries a large share of the
    # untruncated power target (asserted below), so a proposal that ignores top-k leaves the support at
    # once (the exact-law test's problem puts < 1e-4 of the proposal there: it cannot see that bug). One block
    # (the first extension and every move propose with top-k): one program, a quarter of the 3-block compile.
    problem, horizon, alpha = random_problem(7, 3, 1, 3, logit_scale=0.3), 3, 2.5
    config = psmc.MHConfig(horizon=horizon, block_size=horizon, num_steps=4, alpha=alpha, temperature=1.0, top_k=2)
    inside = np.exp(exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, "policy", 2)[0]) > 0
    untruncated = np.exp(exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, "policy", None)[0])
    assert untruncated[~inside].sum() > 0.2  # the check has power: off-support plans are common without top-k
    freq = plan_frequencies(problem, run_chains(problem, config).tokens)
    assert freq[~inside].sum() == 0, "a chain left the top-k support"


def test_the_block_loop_is_traced_once_whatever_the_number_of_blocks():
    # Blocks run in a fori_loop (one traced body), so the program, and its compile time, does not grow with
    # P / B: B = 1 (three blocks) and B = 3 (one block) give jaxprs of the same size (12 equations). Unrolled
    # in Python, as before 2026-12-22, they gave 44 and 21 (and three blocks 2.4x the compile time).
    problem = PROBLEM

    def num_equations(block_size):
        config = psmc.MHConfig(horizon=3, block_size=block_size, num_steps=2)
        closed = jax.make_jaxpr(lambda k: psmc.mh_plan(k, problem.policy, problem.world, problem.state0, config))(
            jax.random.PRNGKey(0))
        return len(closed.jaxpr.eqns)

    assert num_equations(1) == num_equations(3)
