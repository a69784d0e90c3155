"""Resampling from unnormalised log weights: systematic (the paper's), stratified, multinomial.

Each scheme returns ``int32[num]`` ancestor indices in [0, N). Edge cases handled for all:
- NaN weights are treated as -inf; a zero-weight particle (at either end of the array, or in the
  middle) is never selected;
- the float32 cumulative sum may end below the total: positions are scaled by the computed total
  and clamped strictly below it with ``nextafter``, and the search uses ``side="right"``, so a
  trailing run of zero-weight particles can never be hit;
- when every weight is -inf/NaN the weights are taken as uniform (``weights.all_invalid`` flags it).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from psmc.config import _check_int
from psmc.keys import check_key
from psmc.weights import all_invalid, check_log_weights, sanitize_log_weights

Array = jax.Array


def _check_key_and_num(key: Array, num: int) -> int:
    """``num``, the number of indices drawn, as a Python int >= 1 (it fixes the output's shape), once ``key``
    is checked to be one PRNG key."""
    check_key(key)
    _check_int("num", num, 1)
    return int(num)


def _cumulative_weights(log_weights: Array) -> Array:
    """float[N] unnormalised log weights -> float[N] cumulative (unnormalised, max-shifted) weights."""
    check_log_weights(log_weights)
    lw = sanitize_log_weights(log_weights)
    lw = jnp.where(all_invalid(lw), 0.0, lw)
    lw = jnp.where(lw == jnp.inf, 0.0, jnp.where(jnp.any(lw == jnp.inf), -jnp.inf, lw))
    weights = jnp.exp(lw - jnp.max(lw))
    return jnp.cumsum(weights)


def _invert_cdf(cumulative: Array, uniforms: Array) -> Array:
    """Indices i with cumulative[i-1] <= u * total < cumulative[i], for uniforms u in [0, 1)."""
    total = cumulative[-1]
    positions = jnp.minimum(uniforms * total, jnp.nextafter(total, jnp.zeros_like(total)))
    idx = jnp.searchsorted(cumulative, positions, side="right")
    return jnp.clip(idx, 0, cumulative.shape[0] - 1).astype(jnp.int32)


def systematic_resample(key: Array, log_weights: Array, num: int) -> Array:
    """int32[num]: systematic resampling, u_k = (k + U) / num with one U ~ Unif[0, 1) (paper.md 3.2)."""
    num = _check_key_and_num(key, num)
    u = (jnp.arange(num) + jax.random.uniform(key, ())) / num
    return _invert_cdf(_cumulative_weights(log_weights), u)


def stratified_resample(key: Array, log_weights: Array, num: int) -> Array:
    """int32[num]: stratified resampling, u_k = (k + U_k) / num with independent U_k ~ Unif[0, 1)."""
    num = _check_key_and_num(key, num)
    u = (jnp.arange(num) + jax.random.uniform(key, (num,))) / num
    return _invert_cdf(_cumulative_weights(log_weights), u)


def multinomial_resample(key: Array, log_weights: Array, num: int) -> Array:
    """int32[num]: multinomial resampling, num i.i.d. draws from the normalised weights."""
    num = _check_key_and_num(key, num)
    u = jax.random.uniform(key, (num,))
    return _invert_cdf(_cumulative_weights(log_weights), u)


RESAMPLERS = {
    "systematic": systematic_resample,
    "stratified": stratified_resample,
    "multinomial": multinomial_resample,
}
