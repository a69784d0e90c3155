"""One closed-loop rollout for every jitted episode loop (in the style of gymnax's RolloutWrapper and
Brax's unroll): the toy policy's evaluation, the learned model's real rollouts and its training data
(exploring and planned), the execution of a plan's chunks in the batched benchmark episodes, and the
ManiSkill policy's expert demonstrations and DAgger episodes (``policies.maniskill_expert``,
``policies.maniskill_dagger``).

``unroll(world, act, state0, keys)`` scans the chunk keys: at each chunk boundary
``act(state, key) -> (actions float[K, A], step_key)`` chooses the chunk (a decoded policy sample, a plan's
first chunk, ...) and the key its world step uses; the world then executes the chunk. ``act`` may
return a third element, any pytree it wants recorded per chunk (DAgger's expert label), stacked into
``Unrolled.aux``. How a caller splits its key is its own business, so each keeps its random numbers.
Traced, vmappable over keys.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax

Array = jax.Array


class Unrolled(NamedTuple):
    """Per chunk (leading axis C = number of keys): the boundary state before the chunk, the executed
    actions, the state after it, the world's info dict and what ``act`` recorded (None if nothing)."""

    states: Any
    actions: Array
    next_states: Any
    info: dict
    aux: Any = None


def unroll(world: Any, act: Callable[[Any, Array], tuple], state0: Any, keys: Array) -> tuple[Any, Unrolled]:
    """(final state, Unrolled) from ``state0``: one chunk per entry of ``keys`` (an array or pytree of
    leading axis C, handed to ``act`` entry by entry). ``act(state, key)`` returns ``(actions, step_key)``
    or ``(actions, step_key, aux)``."""

    def chunk(state, key):
        actions, step_key, *aux = act(state, key)
        if len(aux) > 1:
            raise ValueError(f"act must return (actions, step_key) or (actions, step_key, aux), got {2 + len(aux)} items")
        next_state, info = world.step(state, actions, step_key)
        return next_state, Unrolled(state, actions, next_state, info, aux[0] if aux else None)

    return jax.lax.scan(chunk, state0, keys)
