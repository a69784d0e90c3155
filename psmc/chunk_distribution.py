"""The factorised chunk pmf of a binned chunk head and its tempered / truncated variants.

paper.md 3.2 and A.3: q(A = a | x) = prod_j softmax(z_j)(a_j) over J slots with B bins each.
A.5: raising it to the power alpha rescales the logits, so the tempered proposal with temperature
beta is prod_j softmax(z_j / beta)(a_j). Top-k truncation keeps, per slot, the k largest logits
(ties broken by bin index, exactly k kept) and renormalises; the kept set does not depend on the
temperature, so the truncated proposal and the truncated target share one support.

Shapes: logits float[J, B], tokens int32[J]. Nothing here is batched: callers vmap.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def check_logits_shape(logits: Array, where: str = "policy.logits(obs)") -> None:
    """Trace-time check that a policy returned float[J, B] logits; raises ValueError otherwise."""
    shape = getattr(logits, "shape", None)
    dtype = getattr(logits, "dtype", None)
    if shape is None or len(shape) != 2 or shape[0] < 1 or shape[1] < 1:
        raise ValueError(
            f"{where} must return float[J, B] logits (J token slots, B bins), got shape {shape}"
        )
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"{where} must return floating-point logits, got dtype {dtype}")


def sanitize_logits(logits: Array) -> tuple[Array, Array]:
    """float[J, B] -> (float[J, B], bool[]): logits safe to sample from, and whether they were valid.

    Invalid logits (any NaN, any +inf, or a slot whose bins are all -inf) are replaced by zeros so
    that sampling still yields in-range tokens; the caller gives such a particle weight -inf.
    """
    has_nan = jnp.any(jnp.isnan(logits))
    has_pos_inf = jnp.any(logits == jnp.inf)
    empty_slot = jnp.any(jnp.all(logits == -jnp.inf, axis=-1))
    valid = ~(has_nan | has_pos_inf | empty_slot)
    return jnp.where(valid, logits, jnp.zeros_like(logits)), valid


def truncate_top_k(logits: Array, top_k: int | None) -> Array:
    """float[J, B] -> float[J, B] with all but the top_k bins of each slot set to -inf.

    ``top_k=None`` (or >= B) leaves the logits unchanged. Exactly k bins are kept per slot.
    """
    num_bins = logits.shape[-1]
    if top_k is None or top_k >= num_bins:
        return logits
    _, keep = jax.lax.top_k(logits, top_k)
    mask = jnp.zeros(logits.shape, dtype=bool)
    mask = jax.vmap(lambda m, k: m.at[k].set(True))(mask, keep)
    return jnp.where(mask, logits, -jnp.inf)


def tempered_logits(logits: Array, inverse_temperature: Array, top_k: int | None = None) -> Array:
    """float[J, B] truncate(z) * inverse_temperature: unnormalised logits of q_{theta, beta} (A.3, A.5)."""
    return truncate_top_k(logits, top_k) * inverse_temperature


def tempered_log_probs(logits: Array, inverse_temperature: Array, top_k: int | None = None) -> Array:
    """float[J, B] log softmax(truncate(z) * inverse_temperature), the log pmf of q_{theta, beta} (A.3).

    ``inverse_temperature`` is 1/beta; under Power-SMC's proposal it is the chunk exponent a_m (A.5).
    """
    return jax.nn.log_softmax(tempered_logits(logits, inverse_temperature, top_k), axis=-1)


def base_log_probs(logits: Array) -> Array:
    """float[J, B] log softmax(z), the untruncated base policy log pmf log q_theta (A.3)."""
    return jax.nn.log_softmax(logits, axis=-1)


def chunk_log_prob(log_probs: Array, tokens: Array) -> Array:
    """float[]: sum_j log_probs[j, tokens[j]], the log pmf of a whole chunk (3.2 factorisation)."""
    return jnp.sum(pick(log_probs, tokens))


def pick(values: Array, tokens: Array) -> Array:
    """float[..., J]: values[..., j, tokens[..., j]] for values float[..., J, B], tokens int[..., J]."""
    return jnp.take_along_axis(values, tokens[..., None].astype(jnp.int32), axis=-1)[..., 0]


def chunk_log_prob_of_logits(logits: Array, tokens: Array) -> Array:
    """float[]: sum_j [z_j(tokens_j) - logsumexp(z_j)], the chunk log pmf straight from logits.

    Same value as ``chunk_log_prob(log_softmax(z), tokens)`` without materialising the normalised
    float[J, B] array (one reduction per slot, then a gather).
    """
    return jnp.sum(pick(logits, tokens) - jax.nn.logsumexp(logits, axis=-1))


def sample_tokens(key: Array, log_probs: Array) -> Array:
    """int32[J]: one token per slot from (possibly unnormalised, truncated) log pmf float[J, B]."""
    return jax.random.categorical(key, log_probs, axis=-1).astype(jnp.int32)


def log_power_normalizer(logits: Array, alpha: Array, top_k: int | None = None) -> Array:
    """float[]: log Z_m(alpha | x) = log sum_a q(a | x)^alpha = (1 - alpha) H_alpha(q) (A.4, A.7).

    With top-k the sum runs over the truncated support (the support of the truncated target).
    """
    log_q = jnp.where(truncate_top_k(logits, top_k) == -jnp.inf, -jnp.inf, base_log_probs(logits))
    return jnp.sum(jax.nn.logsumexp(alpha * log_q, axis=-1))
