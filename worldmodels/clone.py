"""Randomness that lives in the state: any key-driven world turned into a clonable simulator.

The WorldModel protocol (API.md) draws a world's randomness from the ``key`` argument of
``step(state, actions, key)``: the planner's keys decide what an imagined chunk realises, so an
imagined future and the real one differ even from the same state. paper.md's setting is different:
the planner's world model is the simulator *restored to the real state*, a deterministic simulator
whose random stream is part of its state, so a plan executed in the environment unfolds exactly as it
did in imagination (the weights still use policy log-probabilities only).

:class:`ClonableWorld` wraps any key-driven world ``W`` (the toy world, the tabular world, the
ManiSkill bridge with action noise, a user's world) into exactly that. Its state is
:class:`CloneState` ``(inner, rng)``: the wrapped world's state and a PRNG key carried with it. Each
chunk splits the carried key, ``(k_chunk, k_next) = split(rng)``, steps ``W`` with ``k_chunk`` and
carries ``k_next``; the ``key`` argument of ``step`` is unused. Copying a state therefore copies its
future: every particle restored to the real state (``psmc.power_smc`` broadcasts ``state0``) realises
the same noise as the environment for the same actions, including scheduled random events such as
the toy world's mid-episode reposition, whose target is drawn from the chunk's key.

The planner world models of the benchmark (``--world-model``) are views of one environment:

- ``clone``: :class:`ClonableWorld` itself: the planner's model is the environment, state and RNG
  copied (paper.md's setting);
- ``resampled``: :class:`ResampledWorld`: the same simulator on the same :class:`CloneState`, its
  random draws redrawn from the planner's ``key`` (the carried RNG passes through untouched);
- ``learned``: a model trained from logged data (``worldmodels.learned``), reserved here.

Common random numbers survive: the environment's stream is fixed by the key it was reset (or
:meth:`ClonableWorld.attach` -ed) with and is split once per chunk whatever the actions, so two methods
run from the same episode key see the same environment noise chunk for chunk.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from psmc.keys import check_key
from psmc.protocols import check_methods

Array = jax.Array

WORLD_MODELS = ("clone", "resampled", "learned")  # names of the planner world models (API.md)


def key_data(key: Array) -> Array:
    """uint32[2] raw data of a PRNG key (typed ``jax.random.key`` or legacy ``PRNGKey``)."""
    return jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key


class CloneState(NamedTuple):
    """A world state with its random stream. inner: the wrapped world's state (any pytree);
    rng: uint32[2] key data of the stream that drives the next chunk (leading batch axes allowed)."""

    inner: Any
    rng: Array


def _static_sizes(world: Any) -> dict:
    return {n: getattr(world, n) for n in ("chunk_len", "episode_steps", "num_chunks") if hasattr(world, n)}


class ClonableWorld(NamedTuple):
    """A clonable simulator: ``world``'s randomness comes from the RNG carried in the state.

    ``world``: any pytree with ``observe(state)`` and ``step(state, actions, key)`` (and optionally
    ``reset(key)``). Static sizes (``chunk_len``, ``episode_steps``, ``num_chunks``) are forwarded.
    """

    world: Any

    def attach(self, inner: Any, key: Array) -> CloneState:
        """A CloneState holding ``inner`` whose future randomness is the stream seeded by ``key``."""
        return CloneState(inner, key_data(key))

    def reset(self, key: Array) -> CloneState:
        """``world.reset`` with one half of ``key``; the other half seeds the carried stream (a world without
        ``reset``: ``attach`` a state of it instead)."""
        check_key(key)
        if not callable(getattr(self.world, "reset", None)):
            raise ValueError(f"world.reset: {type(self.world).__name__} has no reset(key); attach a state of it "
                             "instead: ClonableWorld(world).attach(state, key)")
        k_reset, k_stream = jax.random.split(key)
        return self.attach(self.world.reset(k_reset), k_stream)

    def observe(self, state: CloneState) -> Any:
        return self.world.observe(state.inner)

    def step(self, state: CloneState, actions: Any, key: Array = None) -> tuple[CloneState, dict]:
        """One chunk driven by the carried stream: (k_chunk, k_next) = split(rng). ``key`` is unused."""
        del key
        k_chunk, k_next = jax.random.split(jax.random.wrap_key_data(state.rng))
        inner, info = self.world.step(state.inner, actions, k_chunk)
        return CloneState(inner, key_data(k_next)), info

    def __getattr__(self, name: str):
        sizes = _static_sizes(tuple.__getitem__(self, 0))
        if name in sizes:
            return sizes[name]
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")


class ResampledWorld(NamedTuple):
    """The same simulator on the same CloneState, its random draws redrawn from the planner's key
    (today's ``resampled`` planner model); the carried stream is passed through unchanged."""

    world: Any

    def reset(self, key: Array) -> CloneState:
        return ClonableWorld(self.world).reset(key)

    def observe(self, state: CloneState) -> Any:
        return self.world.observe(state.inner)

    def step(self, state: CloneState, actions: Any, key: Array) -> tuple[CloneState, dict]:
        inner, info = self.world.step(state.inner, actions, key)
        return CloneState(inner, state.rng), info

    def __getattr__(self, name: str):
        return ClonableWorld.__getattr__(self, name)


def clonable(world: Any) -> ClonableWorld:
    """``world`` as a clonable simulator (unchanged if it already is one); ``world`` must have ``observe`` and
    ``step`` (the WorldModel protocol; a ValueError naming it otherwise), and ``reset(key)`` for the clone's
    ``reset`` (without it, ``attach`` a state)."""
    check_methods("world", world, ("observe", "step"))
    return world if isinstance(world, ClonableWorld) else ClonableWorld(world)


def planner_world(env: ClonableWorld, world_model: str) -> Any:
    """The planner's world model named ``world_model`` for the environment ``env``.

    ``"clone"``: ``env`` itself; ``"resampled"``: :class:`ResampledWorld` over the same simulator.
    ``"learned"`` needs a trained model and is built by ``worldmodels.learned``; any other name is a
    ValueError naming ``world_model``.
    """
    if not isinstance(env, ClonableWorld):
        raise ValueError(f"env must be a worldmodels.clone.ClonableWorld, got {type(env).__name__}")
    if world_model == "clone":
        return env
    if world_model == "resampled":
        return ResampledWorld(env.world)
    if world_model == "learned":
        raise ValueError("world_model: 'learned' needs a trained model; build it with worldmodels.learned")
    raise ValueError(f"world_model: unknown planner world model {world_model!r}; expected one of {WORLD_MODELS}")
