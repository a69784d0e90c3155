"""Pytree helpers of the samplers: every leaf of a world-state pytree handled alike (private to psmc).

Batched trees carry a leading particle axis N (smc) or boundary axis P + 1 (mh)."""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array


def broadcast_state(state: Any, num: int) -> Any:
    """Stacks ``num`` copies of one (unbatched) world state along a new leading axis."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (num,) + jnp.shape(x)), state)


def take_particles(tree: Any, index: Array) -> Any:
    """Gathers entries ``index`` (int32[N]) of the leading axis from every leaf of a batched pytree."""
    return jax.tree_util.tree_map(lambda x: jnp.take(x, index, axis=0), tree)


def get_at(tree: Any, index: Array) -> Any:
    """Entry ``index`` (int32[]) of the leading axis of every leaf."""
    return jax.tree_util.tree_map(lambda x: x[index], tree)


def set_at(tree: Any, index: Array, value: Any) -> Any:
    """``tree`` with entry ``index`` of every leaf's leading axis replaced by ``value``'s leaf."""
    return jax.tree_util.tree_map(lambda x, v: x.at[index].set(v), tree, value)


def where(condition: Array, if_true: Any, if_false: Any) -> Any:
    """Leafwise ``jnp.where(condition, if_true, if_false)`` of two pytrees of one structure."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(condition, a, b), if_true, if_false)
