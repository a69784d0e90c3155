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


def base_log_probs(logits: Array) -> Array:
    """float[J, B] log softmax(z), the untruncated base policy log pmf log q_theta (A.3)."""
    return jax.nn.log_softmax(logits, axis=-1)


def pick(values: Array, tokens: Array) -> Array:
    """float[..., J]: values[..., j, tokens[..., j]] for values float[..., J, B], tokens int[..., J]."""
    return jnp.take_along_axis(values, tokens[..., None].astype(jnp.int32), axis=-1)[..., 0]


def chunk_log_prob_of_logits(logits: Array, tokens: Array) -> Array:
    """float[]: sum_j [z_j(tokens_j) - logsumexp(z_j)], the chunk log pmf straight from logits.

    Computed without materialising the normalised float[J, B] array (one reduction per slot, then
    a gather).
    """
    return jnp.sum(pick(logits, tokens) - jax.nn.logsumexp(logits, axis=-1))


def sample_tokens_and_log_prob(key: Array, logits: Array) -> tuple[Array, Array]:
    """(int32[J], float[]): one token per slot from softmax(logits) by inverse CDF, and the chunk's log pmf.

    ``logits`` float[J, B] may be unnormalised and contain -inf (truncated bins). One uniform u_j per
    slot is mapped through the slot's cumulative weights: token_j is the first bin whose cumulative
    weight exceeds u_j * total_j (positions clamped strictly below the total with ``nextafter``), so
    a zero-weight bin is never chosen. The log pmf reuses the same normaliser,
    log q(a) = sum_j [z_j(a_j) - max_j - log total_j]. Tokens are in range even for invalid logits.
    One uniform per slot (instead of B Gumbel draws) makes this the cheap part of a chunk proposal.
    """
    peak = jnp.max(logits, axis=-1, keepdims=True)
    peak = jnp.where(jnp.isfinite(peak), peak, 0.0)
    cumulative = jnp.cumsum(jnp.exp(logits - peak), axis=-1)
    total = cumulative[..., -1]
    u = jax.random.uniform(key, total.shape)
    position = jnp.minimum(u * total, jnp.nextafter(total, jnp.zeros_like(total)))
    tokens = jnp.sum(cumulative <= position[..., None], axis=-1)
    tokens = jnp.clip(tokens, 0, logits.shape[-1] - 1).astype(jnp.int32)
    log_prob = jnp.sum(pick(logits, tokens) - peak[..., 0] - jnp.log(total))
    return tokens, log_prob


def propose_tokens(key: Array, logits: Array, inverse_temperature: Array,
                   top_k: int | None) -> tuple[Array, Array, Array, Array]:
    """One chunk from the tempered (and truncated) proposal, for Power-SMC and MH alike (3.2, A.3-A.5).

    Tokens int32[J] drawn from ``inverse_temperature * truncate(z)`` by inverse CDF, with their
    proposal log q_beta (float[], the sampler's own normaliser) and base log q (float[], one
    logsumexp per slot of the untruncated logits), and ``valid`` (bool[]). The base logsumexp flags
    invalid logits for free: it is NaN / +inf / -inf exactly when a slot holds a NaN, a +inf or no
    admissible bin. For invalid logits the tokens are still in-range bins, log q is -inf and log q_beta
    0, so the caller's weight or acceptance ratio drops the chunk without a NaN.
    """
    tokens, log_q_beta = sample_tokens_and_log_prob(key, tempered_logits(logits, inverse_temperature, top_k))
    base_lse = jax.nn.logsumexp(logits, axis=-1)  # float[J]
    valid = jnp.all(jnp.isfinite(base_lse))
    log_q = jnp.where(valid, jnp.sum(pick(logits, tokens) - base_lse), -jnp.inf)
    return tokens, log_q, jnp.where(valid, log_q_beta, 0.0), valid


def sample_tokens(key: Array, logits: Array) -> Array:
    """int32[J]: one token per slot from (possibly unnormalised, truncated) logits float[J, B]."""
    return sample_tokens_and_log_prob(key, logits)[0]


def log_power_normalizer(logits: Array, alpha: Array, top_k: int | None = None) -> Array:
    """float[]: log Z_m(alpha | x) = log sum_a q(a | x)^alpha = (1 - alpha) H_alpha(q) (A.4, A.7).

    With top-k the sum runs over the truncated support (the support of the truncated target).
    """
    log_q = jnp.where(truncate_top_k(logits, top_k) == -jnp.inf, -jnp.inf, base_log_probs(logits))
    return jnp.sum(jax.nn.logsumexp(alpha * log_q, axis=-1))
