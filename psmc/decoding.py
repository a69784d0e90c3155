"""Plain (low-)temperature decoding of one chunk: the baselines of paper.md 4 and J.

Tokens are drawn slot by slot from softmax(z_j / T) (A.3); temperature 0 means greedy (argmax).
Low-temperature decoding sharpens the local chunk pmf but omits the future correction of A.1.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import psmc.chunk_distribution as cd
from psmc.config import _check_real, _check_scalar
from psmc.keys import check_key
from psmc.protocols import check_methods

Array = jax.Array


def sample_chunk(key: Array, policy: Any, obs: Any, temperature: Array, top_k: int | None = None) -> Array:
    """int32[J]: one chunk sampled from the policy at ``temperature`` (>= 0; 0 is greedy).

    A ``temperature`` that is not a scalar is a ValueError naming it, and so is a concrete negative or
    non-finite one (a traced one's value is not checked: it may vary without recompiling). Invalid
    logits (NaN / +inf / an all -inf slot) fall back to uniform sampling so the tokens are always valid bins.
    """
    check_key(key)
    check_methods("policy", policy, ("logits",))
    _check_scalar("temperature", temperature)
    _check_real("temperature", temperature, 0.0, np.inf, low_open=False)
    logits = policy.logits(obs)
    cd.check_logits_shape(logits)
    clean, _ = cd.sanitize_logits(logits)
    temperature = jnp.asarray(temperature, dtype=clean.dtype)
    greedy = temperature <= 0
    inverse_temperature = jnp.where(greedy, 1.0, 1.0 / jnp.where(greedy, 1.0, temperature))
    sampled = cd.sample_tokens(key, cd.tempered_logits(clean, inverse_temperature, top_k))
    argmax = jnp.argmax(cd.truncate_top_k(clean, top_k), axis=-1).astype(jnp.int32)
    return jnp.where(greedy, argmax, sampled)
