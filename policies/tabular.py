"""A tabular chunk policy: one row of logits float[J, B] per discrete state (psmc.exact's policy)."""
from __future__ import annotations

from typing import NamedTuple

import jax

Array = jax.Array


class TabularPolicy(NamedTuple):
    """``table`` float[S, J, B]; the observation is the state index. Tokens are the actions."""

    table: Array

    def logits(self, obs: Array) -> Array:
        return self.table[obs]

    def decode(self, tokens: Array) -> Array:
        return tokens
