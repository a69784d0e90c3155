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


def assert_remote_steps_equal_local(local, remote, batch) -> None:
    """A remote executor (one Ray actor) gives the local one's bits: the resets of ``reset_batch``, a chunk from
    them, a second chunk from the first one's output states (the restore path) and a single particle."""
    n = batch[1].shape[0]
    assert remote.executor.num_workers == 1 and remote.layout == local.layout
    assert leaves_equal(jax.vmap(remote.reset)(jax.random.split(jax.random.key(3), n)), batch[0])
    ref = jax.vmap(local.step)(*batch)
    got = jax.vmap(remote.step)(*batch)
    assert leaves_equal(got, ref)
    nxt = jax.vmap(local.step)(ref[0], batch[1][::-1], batch[2])
    assert leaves_equal(jax.vmap(remote.step)(got[0], batch[1][::-1], batch[2]), nxt)
    one = jax.tree.map(lambda x: x[:1], batch)
    assert leaves_equal(jax.vmap(remote.step)(*one), jax.tree.map(lambda x: x[:1], ref))
