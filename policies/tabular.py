"""A tabular chunk policy: one row of logits float[J, B] per discrete state (psmc.exact's policy)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array


class TabularPolicy(NamedTuple):
    """``table`` float[S, J, B] (a JAX or numpy array); the observation is the state index. Tokens are the actions."""

    table: Array

    def logits(self, obs: Array) -> Array:
        return jnp.asarray(self.table)[obs]  # a numpy table cannot be indexed by a traced state (un-jitted planners)

    def decode(self, tokens: Array) -> Array:
        return tokens
