"""Log-weight utilities for importance weights kept in log space (paper.md 3.2, Algorithm A1).

All functions take *unnormalised* log weights ``float[N]``. NaN entries are treated as ``-inf``
(a particle that produced a NaN drops out rather than poisoning the population).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def check_log_weights(log_weights: Array) -> None:
    """Refuses (ValueError naming ``log_weights``) anything but a non-empty float[N]; shapes are static,
    so this runs at trace time and costs nothing in the compiled program."""
    shape = jnp.shape(log_weights)
    if len(shape) != 1 or shape[0] == 0:
        raise ValueError(f"log_weights must be float[N] with N >= 1, got shape {shape}")


def sanitize_log_weights(log_weights: Array) -> Array:
    """float[N] -> float[N] with NaN replaced by -inf (and +inf kept: it dominates, as it should)."""
    log_weights = jnp.asarray(log_weights)
    return jnp.where(jnp.isnan(log_weights), -jnp.inf, log_weights)


def all_invalid(log_weights: Array) -> Array:
    """bool[]: True when no particle has a finite-or-positive weight (every entry -inf or NaN)."""
    return jnp.all(sanitize_log_weights(log_weights) == -jnp.inf)


def logsumexp(log_weights: Array) -> Array:
    """float[]: log sum_i exp(w_i), -inf when every weight is -inf/NaN (never NaN)."""
    lw = sanitize_log_weights(log_weights)
    peak = jnp.max(lw)
    safe_peak = jnp.where(jnp.isfinite(peak), peak, 0.0)
    total = jnp.sum(jnp.exp(lw - safe_peak))
    return jnp.where(total > 0, jnp.log(total) + safe_peak, -jnp.inf)


def normalize(log_weights: Array) -> Array:
    """float[N] -> float[N] normalised log weights W_i (logsumexp == 0).

    When every weight is -inf/NaN the result is uniform, ``-log N`` each (see ``all_invalid``).
    """
    lw = sanitize_log_weights(log_weights)
    n = lw.shape[0]
    lse = logsumexp(lw)
    uniform = jnp.full_like(lw, -jnp.log(n))
    return jnp.where(jnp.isfinite(lse), lw - lse, uniform)


def ess(log_weights: Array, log_sum: Array | None = None) -> Array:
    """float[]: effective sample size ESS = (sum_i W_i^2)^-1 of paper.md 3.2, from unnormalised logs.

    Computed as exp(2 lse(w) - lse(2w)); 0 when every weight is -inf/NaN. ``log_sum`` may pass
    lse(w) when the caller already has it (saves one reduction).
    """
    check_log_weights(log_weights)
    lw = sanitize_log_weights(log_weights)
    lse1 = logsumexp(lw) if log_sum is None else log_sum
    lse2 = logsumexp(2.0 * lw)
    return jnp.where(jnp.isfinite(lse1), jnp.exp(2.0 * lse1 - lse2), 0.0)


def log_mean_exp(log_weights: Array) -> Array:
    """float[]: log (1/N) sum_i exp(w_i); -inf when every weight is -inf/NaN."""
    lw = jnp.asarray(log_weights)
    return logsumexp(lw) - jnp.log(lw.shape[0])


def log_evidence_increment(new_log_weights: Array, old_log_weights: Array) -> Array:
    """float[]: lse(new) - lse(old), the log of the SMC estimate of Z_{m+1} / Z_m.

    ``old`` are the weights right after the last reset (zeros after a resampling), ``new`` the same
    particles after reweighting. Summed over chunks this telescopes to the standard SMC evidence
    estimator, prod over resampling epochs of the mean incremental weight, so it stays unbiased
    under adaptive (ESS-triggered) resampling. -inf (never NaN) once the population is degenerate.
    """
    old = logsumexp(old_log_weights)
    new = logsumexp(new_log_weights)
    return jnp.where(jnp.isfinite(old), new - old, -jnp.inf)


def conditional_ess(log_weights: Array, log_increments: Array) -> Array:
    """float[]: conditional ESS of an incremental reweighting (Zhou, Johansen & Aston 2016).

    With W_i the normalised current weights and u_i the log increments,

        CESS = N (sum_i W_i e^{u_i})^2 / sum_i W_i e^{2 u_i}                 in [0, N],

    the ESS the reweighting alone leaves: N when every increment is equal, whatever the current
    weights (after a resampling, W uniform, it is the ESS of the increments). Particles with weight
    -inf do not count. N when every weight is -inf/NaN (no reweighting can make it worse).
    """
    lw = normalize(log_weights)
    u = jnp.where(lw == -jnp.inf, 0.0, sanitize_log_weights(log_increments))
    n = lw.shape[0]
    log_mean = logsumexp(lw + u)  # log sum W e^u
    log_second = logsumexp(lw + 2.0 * u)  # log sum W e^{2u}
    value = n * jnp.exp(2.0 * log_mean - log_second)
    return jnp.where(all_invalid(log_weights), jnp.float32(n), jnp.where(jnp.isfinite(log_mean), value, 0.0))
