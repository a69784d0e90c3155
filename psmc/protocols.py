"""The two duck-typed protocols psmc plans with (API.md, "Protocols").

A policy and a world model are JAX pytrees (NamedTuple, chex/flax dataclass, equinox Module, ...)
so that their array leaves (weights, transition tables) are traced and changing them never
recompiles. psmc only ever calls the methods below, always under ``jax.vmap`` over particles.
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax

Array = jax.Array
State = Any


@runtime_checkable
class ChunkPolicy(Protocol):
    """A chunk policy over J = K * d_act quantized token slots with B bins each (paper.md A.3)."""

    def logits(self, obs: Any) -> Array:
        """float[J, B] pre-softmax logits z_{m,j}(b | x_m); -inf marks a bin that may never be chosen."""

    def decode(self, tokens: Array) -> Any:
        """int32[J] tokens -> what the world consumes (e.g. float[K, d_act] actions)."""


@runtime_checkable
class WorldModel(Protocol):
    """A stateless world model: all state is an explicit pytree (gymnax/Brax convention)."""

    def observe(self, state: State) -> Any:
        """The policy's input x_m at a replanning boundary."""

    def step(self, state: State, actions: Any, key: Array) -> tuple[State, dict]:
        """Roll ONE chunk (K low-level steps) from a boundary state to the next one.

        ``key`` is a fresh PRNG key for this particle and chunk (deterministic worlds ignore it).
        ``info`` is a dict pytree; reserved keys: ``"log_prob"`` float[] = log T(xi | s, A) of the
        realised segment (needed only for ``target="full"``), ``"success"`` bool[K].
        """
