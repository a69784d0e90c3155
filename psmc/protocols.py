"""The two duck-typed protocols psmc plans with (API.md, "Protocols").

A policy and a world model are JAX pytrees (NamedTuple, chex/flax dataclass, equinox Module, ...)
so that their array leaves (weights, transition tables) are traced and changing them never
recompiles. psmc only ever calls the methods below, always under ``jax.vmap`` over particles.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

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
        """Roll ONE chunk (K low-level steps) from a boundary state to the next one, a state of the same pytree
        structure, leaf shapes and dtypes (the planners carry and stack states; ``step_world`` checks it).

        ``key`` is a fresh PRNG key for this particle and chunk (deterministic worlds ignore it).
        ``info`` is a dict pytree; reserved keys: ``"log_prob"`` float[] = log T(xi | s, A) of the
        realised segment (needed only for ``target="full"``), ``"success"`` bool[K].
        """


def check_methods(name: str, obj: Any, methods: tuple[str, ...]) -> None:
    """ValueError naming the argument ``name`` when ``obj`` lacks one of ``methods`` (callables)."""
    missing = [m for m in methods if not callable(getattr(obj, m, None))]
    if missing:
        wanted = " and ".join([", ".join(methods[:-1]), methods[-1]] if len(methods) > 1 else methods)
        raise ValueError(f"{name} must implement {wanted}; {type(obj).__name__} lacks {missing}")


def check_protocols(policy: Any, world: Any) -> None:
    """ValueError naming ``policy`` or ``world`` when it lacks a method of its protocol (``ChunkPolicy``:
    logits, decode; ``WorldModel``: observe, step), raised before any tracing."""
    check_methods("policy", policy, ("logits", "decode"))
    check_methods("world", world, ("observe", "step"))


def check_state(state0: Any) -> None:
    """ValueError unless ``state0`` (one boundary state of the world) has an array leaf: the planners
    batch particles along the leaves' leading axis."""
    if not jax.tree_util.tree_leaves(state0):
        raise ValueError(f"state0 must be a pytree with at least one array leaf (the world's state), got {state0!r}")


def step_world(world: Any, state: State, actions: Any, key: Array) -> tuple[State, dict]:
    """``world.step(state, actions, key)``, with a ValueError naming ``world.step`` (at trace time) unless it
    returns the protocol's pair ``(next_state, info)`` with ``info`` a dict and ``next_state`` a boundary state
    like ``state``: the same pytree structure, leaf shapes and dtypes (the planners carry, stack and resample
    states; a changed shape was a scan's type error in power_smc and silently broadcast in mh_plan)."""
    out = world.step(state, actions, key)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], Mapping)):
        got = (f"a tuple of {len(out)}" if isinstance(out, tuple) else
               f"an array of shape {tuple(out.shape)}" if hasattr(out, "shape") else type(out).__name__)
        raise ValueError(f"world.step(state, actions, key) must return (next_state, info) with info a dict, got {got}")
    _check_like(state, out[0])
    return out


def _check_like(state: State, next_state: State) -> None:
    """ValueError naming world.step unless ``next_state`` has ``state``'s structure, leaf shapes and dtypes."""
    leaves, tree = jax.tree_util.tree_flatten_with_path(state)
    next_leaves, next_tree = jax.tree_util.tree_flatten(next_state)
    if next_tree != tree:
        raise ValueError(f"world.step must return a next state of the input state's pytree structure: {tree}, "
                         f"got {next_tree}")
    for (path, a), b in zip(leaves, next_leaves):
        was, now = (f"{jnp.result_type(x).name}{list(jnp.shape(x))}" for x in (a, b))
        if was != now:
            raise ValueError(f"world.step must return a next state of the input state's shapes and dtypes: "
                             f"state{jax.tree_util.keystr(path)} is {was}, the next state's {now}")


def segment_log_prob(info: dict, target: str, shape: tuple[int, ...]) -> Array:
    """float[shape] log T(xi | s, A) of the realised segments, ``info["log_prob"]`` reshaped, for target "full"
    (a ValueError when the world does not return it); zeros for target "policy", which ignores it."""
    if target == "policy":
        return jnp.zeros(shape)
    if "log_prob" not in info:
        raise ValueError('target="full" needs the world to return info["log_prob"] = log T(xi | s, A)')
    return jnp.reshape(info["log_prob"], shape)
