"""A tabular world: S states, a chunk transition table, the oracle's world (psmc.exact).

The state is an int32[] index; the observation is the state itself. A chunk of J tokens with B
bins each is mapped to its mixed-radix chunk index c (slot 0 most significant, as
``psmc.exact.chunk_index``), and the next boundary state is drawn from T(. | s, c). One chunk is
one low-level step here (K = 1).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class TabularWorld:
    """World model over S states. ``log_transition`` float[S, C, S] = log T(s' | s, c)."""

    log_transition: Array  # float[S, C, S]
    success_states: Array  # bool[S] states counted as success (info["success"])
    num_bins: int = 2  # B, static: to turn tokens int32[J] into a chunk index

    @classmethod
    def from_probs(cls, transition, success_states=None, num_bins: int = 2) -> "TabularWorld":
        """Builds the world from probabilities float[S, C, S] (rows sum to 1)."""
        transition = np.asarray(transition, dtype=np.float64)
        if transition.ndim != 3 or transition.shape[0] != transition.shape[2]:
            raise ValueError(f"transition must have shape [S, C, S], got {transition.shape}")
        if not np.allclose(transition.sum(-1), 1.0, atol=1e-6) or np.any(transition < 0):
            raise ValueError("transition rows must be probability vectors over next states")
        if success_states is None:
            success_states = np.zeros(transition.shape[0], dtype=bool)
        if np.shape(success_states) != transition.shape[:1]:  # JAX would clamp a state's index into a shorter one
            raise ValueError(f"success_states must be bool[S] = bool[{transition.shape[0]}] (one flag per state), "
                             f"got shape {np.shape(success_states)}")
        with np.errstate(divide="ignore"):
            log_t = jnp.asarray(np.log(transition), dtype=jnp.float32)
        return cls(log_t, jnp.asarray(success_states, dtype=bool), int(num_bins))

    def observe(self, state: Array) -> Array:
        return state

    def chunk_index(self, tokens: Array) -> Array:
        """int32[]: mixed-radix index of tokens int32[J] (slot 0 most significant)."""
        j = tokens.shape[-1]
        weights = self.num_bins ** jnp.arange(j - 1, -1, -1)
        return jnp.sum(tokens.astype(jnp.int32) * weights).astype(jnp.int32)

    def step(self, state: Array, actions: Array, key: Array) -> tuple[Array, dict]:
        """One chunk from ``state`` under tokens ``actions`` int32[J]; B ** J must be the table's C
        (checked at trace time: a wrong J would index another chunk's row, clamped by JAX)."""
        num_chunks = self.log_transition.shape[1]
        if jnp.ndim(actions) != 1 or self.num_bins ** jnp.shape(actions)[0] != num_chunks:
            raise ValueError(f"actions must be int32[J] tokens with num_bins ** J = {num_chunks} (the table's C), "
                             f"got shape {jnp.shape(actions)} with num_bins = {self.num_bins}")
        row = self.log_transition[state, self.chunk_index(actions)]
        nxt = jax.random.categorical(key, row).astype(jnp.int32)
        info = {"log_prob": row[nxt], "success": self.success_states[nxt][None]}
        return nxt, info

    def reset(self, key: Array) -> Array:
        return jnp.zeros((), jnp.int32)


jax.tree_util.register_pytree_node(
    TabularWorld,
    lambda w: ((w.log_transition, w.success_states), w.num_bins),
    lambda aux, ch: TabularWorld(ch[0], ch[1], aux),
)
