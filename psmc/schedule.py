"""Exponent schedule of chunk-level Power-SMC with exact alpha-ramping (paper.md A.6, Table A1).

Chunk m (0-based) is proposed from the tempered policy with temperature 1 / a_m and weighted
towards the stage target with exponent a_m, where

    a_m = 1 + (alpha - 1) * min(m + 1, R) / R        (R = ramp_chunks > 0)
    a_m = alpha                                      (R = 0: no ramping).

After chunk m the exponent of the prefix target changes from a_m to a_{m+1}; with a_P := alpha
the same rule applies after the last chunk, so an incomplete ramp (R > P) is still corrected
exactly to the target with exponent alpha. The reweighting is (A.6)

    log W <- log W + (a_{m+1} - a_m) * sum_{j <= m} log q(A_j | x_j)   (+ log T_j for target "full").

The adaptive schedule (``schedule="adaptive"``) keeps that reweighting and chooses a_{m+1} after
chunk m from the particles: a_0 = 1 (before the first chunk every particle has the same empty
history, so no reweighting constrains it; the start is the base policy, as adaptive tempering starts
at the prior), and a_{m+1} for m + 1 < P is the largest a in [a_m, alpha] whose reweighting keeps
the conditional ESS (``psmc.weights.conditional_ess``) >= adaptive_ess * N, found by bisection;
a_P = alpha as above (the final exact correction).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from psmc.weights import conditional_ess

Array = jax.Array

BISECTION_STEPS = 24  # the bracket [a_m, alpha] shrinks 2^24-fold: below float32 resolution of a


def chunk_exponents(alpha: Array, horizon: int, ramp_chunks: int) -> Array:
    """float[P + 1]: a_0, ..., a_{P-1} of the stages, and a_P = alpha (the final target)."""
    alpha = jnp.asarray(alpha, dtype=jnp.result_type(float))
    m = jnp.arange(horizon + 1)
    if ramp_chunks == 0:
        exponents = jnp.full((horizon + 1,), alpha)
    else:
        exponents = 1.0 + (alpha - 1.0) * jnp.minimum(m + 1, ramp_chunks) / ramp_chunks
    return exponents.at[horizon].set(alpha)


def stage_reweighting(exponent_now: Array, exponent_next: Array, log_score: Array) -> Array:
    """float[N]: (a_{m+1} - a_m) * log_score, exactly 0 where the exponent does not change (A.6).

    ``log_score`` is the accumulated sum_j log q(A_j | x_j) of each particle's ancestral path; the
    guard keeps 0 * (-inf) from producing NaN for particles that already dropped out.
    """
    delta = exponent_next - exponent_now
    return jnp.where(delta == 0, 0.0, delta * log_score)


def resample_checks(horizon: int, resample_every: int) -> Array:
    """bool[P]: True after chunks m + 1 = D, 2D, ... where the ESS is checked (Algorithm A1, line 14)."""
    m = jnp.arange(horizon)
    return (m + 1) % resample_every == 0


def adaptive_next_exponent(log_weights: Array, log_score: Array, exponent_now: Array, alpha: Array,
                           min_ess_fraction: Array, steps: int = BISECTION_STEPS) -> Array:
    """float[]: the largest a in [a_m, alpha] with CESS(log W, (a - a_m) log_score) >= fraction * N.

    ``log_weights`` float[N] are the particles' weights after chunk m (its increment included, before
    the stage reweighting), ``log_score`` float[N] their accumulated log q (+ log T) of A.6.
    CESS(delta) = N exp(2 K(delta) - K(2 delta)) with K the cumulant generating function of
    log_score under W (convex), so it does not increase in delta and bisection finds the boundary;
    alpha itself when it is feasible, else the last feasible point of ``steps`` halvings (so the
    result always keeps the target; a_m, delta = 0, has CESS = N).
    """
    n = log_weights.shape[0]
    threshold = min_ess_fraction * n

    def feasible(a):
        return conditional_ess(log_weights, stage_reweighting(exponent_now, a, log_score)) >= threshold

    def halve(_, bracket):
        low, high = bracket
        mid = 0.5 * (low + high)
        ok = feasible(mid)
        return jnp.where(ok, mid, low), jnp.where(ok, high, mid)

    low, _ = jax.lax.fori_loop(0, steps, halve, (exponent_now, alpha))
    return jnp.where(feasible(alpha), alpha, low)
