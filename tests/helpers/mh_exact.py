"""The exact output law of suffix-regeneration MH (Algorithm A2, paper.md B, D) after finitely many
moves on a tabular problem, by enumeration: the oracle of the MH tests (no convergence slack).

A chain's state is its path x = (A_0, s_1, ..., A_{L-1}, s_L) over the current L chunks (MH stores
the boundary states, so the path, not only the plan, is the chain's state). Growing block m extends
the path by chunks mB..L-1 drawn from q_beta(. | s_j) T(. | s_j, A_j); a move picks r uniformly in
0..L-1, redraws the suffix r..L-1 the same way and accepts with min(1, exp Delta). Appendix B's
Delta is S_r(x') - S_r(x) with

    S_r(x) = sum_{j >= r} [alpha log q(A_j | s_j) - log q_beta(A_j | s_j) (+ (alpha - 1) log T_j, "full")],

so one move is the kernel K[x, x'] = (1/L) sum_r [x'_{<r} = x_{<r}] Q_r(x') min(1, exp(S_r(x') - S_r(x)))
plus the rejected mass on the diagonal. The law after the last block's moves, marginalised to
plans, is what ``mh_plan`` returns; ``stationary_gap`` checks the target is invariant under K.
"""
from __future__ import annotations

import numpy as np

from psmc import exact
from tests.helpers.smc_asymptotics import _Paths


def _terms(problem, length: int, alpha: float, temperature: float, target: str, top_k):
    paths = _Paths(problem, length, top_k)
    log_qb = exact.chunk_log_pmf(problem.logits, temperature, top_k)[paths.states, paths.chunks]  # float[L, n]
    rollout = (alpha - 1.0) * paths.log_t if target == "full" else 0.0 * paths.log_t
    with np.errstate(invalid="ignore"):
        score = alpha * paths.log_q - log_qb + np.where(np.isfinite(rollout), rollout, 0.0)
    return paths, log_qb + paths.log_t, score


def move_kernel(problem, length: int, alpha: float, temperature: float, target: str = "policy",
                top_k: int | None = None) -> np.ndarray:
    """float[n, n] one MH move on paths of ``length`` chunks (n = (C S)^length)."""
    paths, log_prop, score = _terms(problem, length, alpha, temperature, target, top_k)
    n = log_prop.shape[1]
    kernel = np.zeros((n, n))
    for r in range(length):
        block = paths.width ** (length - r)  # paths sharing chunks/states before r are contiguous
        q_suffix = np.exp(np.sum(log_prop[r:], axis=0))
        s_suffix = np.sum(score[r:], axis=0)
        for start in range(0, n, block):
            sl = slice(start, start + block)
            with np.errstate(over="ignore", invalid="ignore"):
                accept = np.minimum(1.0, np.exp(s_suffix[sl][None, :] - s_suffix[sl][:, None]))
            accept = np.where(np.isnan(accept), 0.0, accept)
            moves = q_suffix[sl][None, :] * accept / length
            kernel[sl, sl] += moves
            kernel[np.arange(start, start + block), np.arange(start, start + block)] += 1.0 / length - moves.sum(1)
    return kernel


def output_law(problem, horizon: int, block_size: int, num_steps: int, alpha: float, temperature: float,
               target: str = "policy", top_k: int | None = None) -> np.ndarray:
    """float[C**P] log pmf of the plan ``mh_plan`` returns (its exact law after the configured moves)."""
    law = np.ones(1)
    done = 0
    while done < horizon:
        length = min(done + block_size, horizon)
        paths, log_prop, _ = _terms(problem, length, alpha, temperature, target, top_k)
        extension = np.exp(paths.prefix(np.sum(log_prop[done:length], axis=0), length - 1))
        law = np.repeat(law, paths.width ** (length - done)) * extension
        if num_steps:
            law = law @ np.linalg.matrix_power(move_kernel(problem, length, alpha, temperature, target, top_k),
                                               num_steps)
        done = length
    plan = _Paths(problem, horizon, top_k).plan
    with np.errstate(divide="ignore"):
        return np.log(np.bincount(plan, weights=law, minlength=problem.num_bins ** (problem.num_slots * horizon)))


def stationary_gap(problem, horizon: int, alpha: float, temperature: float, target: str = "policy",
                   top_k: int | None = None) -> float:
    """max |pi K - pi| for the target pi over full paths: 0 (to rounding) iff Delta is a correct MH ratio."""
    paths = _Paths(problem, horizon, top_k)
    rollout = alpha if target == "full" else 1.0
    with np.errstate(invalid="ignore"):
        log_pi = np.sum(alpha * paths.log_q + rollout * paths.log_t, axis=0)
    pi = np.exp(log_pi - exact._logsumexp(log_pi))
    kernel = move_kernel(problem, horizon, alpha, temperature, target, top_k)
    return float(np.max(np.abs(pi @ kernel - pi)))
