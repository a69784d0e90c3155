"""Particle batches and a bitwise comparison for the executor tests (Meta-World and ManiSkill alike)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def leaves_equal(a, b) -> bool:
    """Every leaf of two pytrees equal bit for bit."""
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def diverse_batch(world, n: int):
    """(states, actions float32[n, K, 4], keys): n particles made different by one chunk of random actions
    from one reset (``world.step`` vmapped), and the next chunk's random actions."""
    s0 = world.reset(jax.random.key(7))
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), s0)
    keys = jax.random.split(jax.random.key(0), n)
    first = jax.random.uniform(jax.random.key(1), (n, world.chunk_len, 4), minval=-1, maxval=1)
    states, _ = jax.jit(jax.vmap(world.step))(states, first, keys)
    actions = jax.random.uniform(jax.random.key(2), (n, world.chunk_len, 4), minval=-1, maxval=1)
    return states, actions, keys


def reset_batch(world, n: int):
    """(states, actions float32[n, K, 4], keys): n fresh episodes (``world.reset`` vmapped) and random actions."""
    states = jax.vmap(world.reset)(jax.random.split(jax.random.key(3), n))
    actions = jax.random.uniform(jax.random.key(2), (n, world.chunk_len, 4), minval=-1, maxval=1)
    return states, actions, jax.random.split(jax.random.key(0), n)
