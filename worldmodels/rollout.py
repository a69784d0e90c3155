"""One closed-loop rollout for every jitted episode loop (in the style of gymnax's RolloutWrapper and
Brax's unroll): the toy policy's evaluation, the learned model's real rollouts and its training data
(exploring and planned), and the execution of a plan's chunks in the batched benchmark episodes.

``unroll(world, act, state0, keys)`` scans the chunk keys: at each chunk boundary
``act(state, key) -> (actions float[K, A], step_key)`` chooses the chunk (a decoded policy sample, a plan's
first chunk, ...) and the key its world step uses; the world then executes the chunk. How a caller
splits its key is its own business, so each keeps its random numbers. Traced, vmappable over keys.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax

Array = jax.Array


class Unrolled(NamedTuple):
    """Per chunk (leading axis C = number of keys): the boundary state before the chunk, the executed
    actions, the state after it and the world's info dict."""

    states: Any
    actions: Array
    next_states: Any
    info: dict


def unroll(world: Any, act: Callable[[Any, Array], tuple[Array, Array]], state0: Any, keys: Array) -> tuple[Any, Unrolled]:
    """(final state, Unrolled) from ``state0``: one chunk per entry of ``keys`` (an array or pytree of
    leading axis C, handed to ``act`` entry by entry)."""

    def chunk(state, key):
        actions, step_key = act(state, key)
        next_state, info = world.step(state, actions, step_key)
        return next_state, Unrolled(state, actions, next_state, info)

    return jax.lax.scan(chunk, state0, keys)
