"""Suffix-regeneration MH (Algorithm A2) against exact enumeration, and its bookkeeping."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from psmc import exact
from psmc.mh import MHState, log_acceptance_ratio
from tabular_problems import histogram_tolerance, random_problem

CHAINS = 3000


def run_chains(problem, config, chains=CHAINS, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), chains)
    return jax.jit(jax.vmap(lambda k: psmc.mh_plan(k, problem.policy, problem.world, problem.state0, config)))(keys)


@pytest.mark.parametrize("target,block_size,temperature", [("policy", 3, 0.6), ("policy", 1, 1.0), ("full", 2, 0.8)])
def test_many_moves_converge_to_the_exact_target(target, block_size, temperature):
    problem, horizon, alpha = random_problem(21, 3, 1, 3), 3, 2.5
    config = psmc.MHConfig(horizon=horizon, block_size=block_size, num_steps=60, alpha=alpha,
                           temperature=temperature, target=target)
    out = run_chains(problem, config)
    log_p, _ = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, target)
    counts = np.bincount(exact.plan_index(np.asarray(out.tokens), problem.num_bins), minlength=27)
    # Independent chains: multinomial noise of 3000 draws (3 sd per plan) + 0.015 for residual
    # non-convergence after 60 moves per block on a 27-plan space.
    assert exact.total_variation(log_p, counts / CHAINS) < histogram_tolerance(log_p, CHAINS)
    assert 0.0 < float(out.acceptance_rate.mean()) < 1.0


def test_zero_moves_is_closed_loop_decoding_at_the_proposal_temperature():
    problem, horizon = random_problem(8, 2, 2, 2), 2
    config = psmc.MHConfig(horizon=horizon, block_size=1, num_steps=0, alpha=2.5, temperature=0.7)
    out = run_chains(problem, config)
    log_lt = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 0.7)
    counts = np.bincount(exact.plan_index(np.asarray(out.tokens), problem.num_bins), minlength=16)
    assert exact.total_variation(log_lt, counts / CHAINS) < histogram_tolerance(log_lt, CHAINS, bias=0.0)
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


def test_mh_outputs_and_vmap_over_alpha():
    problem = random_problem(9, 3, 2, 2)
    config = psmc.MHConfig(horizon=4, block_size=3, num_steps=8)
    out = jax.jit(psmc.mh_plan)(jax.random.PRNGKey(0), problem.policy, problem.world, problem.state0, config)
    assert out.tokens.shape == (4, 2) and out.tokens.dtype == jnp.int32 and out.log_q.shape == (4,)
    assert np.all(np.isfinite(np.asarray(out.log_q)))
    alphas = jnp.array([1.0, 2.5, 4.0])
    many = jax.jit(jax.vmap(lambda a: psmc.mh_plan(jax.random.PRNGKey(0), problem.policy, problem.world, problem.state0,
                                           psmc.MHConfig(horizon=4, block_size=3, num_steps=8, alpha=a))))(alphas)
    assert many.tokens.shape == (3, 4, 2)
