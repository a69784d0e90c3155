"""The binned chunk policy (paper.md A.3): logits over N_bin bins for each of J = K * d_act slots.

Tokens map to actions as in OpenVLA-OFT: ``num_bins`` uniform bins on the normalised range
[-1, 1], token b -> bin centre c_b = -1 + (b + 1/2) * 2 / num_bins, and the centre is
un-normalised per action dimension with bounds taken from the training actions (OpenVLA-OFT
uses q01/q99 or min/max; the toy policy uses min/max, see ``policies.bc.make_dataset``):
a = (c + 1) / 2 * (high - low) + low. The inverse (actions -> tokens) normalises, clips to
[-1, 1] and takes the bin that contains the value.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policies import mlp


def _check_num_bins(num_bins: int) -> None:
    if int(num_bins) < 1:
        raise ValueError(f"num_bins must be >= 1, got {num_bins}")


def bin_centres(num_bins: int) -> jax.Array:
    """float[num_bins] centres of the uniform bins on [-1, 1] (``num_bins`` >= 1, a Python int)."""
    _check_num_bins(num_bins)
    return -1.0 + (jnp.arange(num_bins, dtype=jnp.float32) + 0.5) * (2.0 / num_bins)


def normalise(actions: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """Map actions float[..., d] with per-dimension bounds low/high float[d] to [-1, 1] (clipped)."""
    span = jnp.maximum(high - low, 1e-8)
    return jnp.clip(2.0 * (actions - low) / span - 1.0, -1.0, 1.0)


def unnormalise(values: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """Inverse of :func:`normalise` on [-1, 1]."""
    return (values + 1.0) / 2.0 * (high - low) + low


def actions_to_tokens(actions: jax.Array, low: jax.Array, high: jax.Array, num_bins: int) -> jax.Array:
    """int32[..., K * d] tokens of action chunks float[..., K, d] (slot j = k * d + i)."""
    _check_num_bins(num_bins)
    v = normalise(actions, low, high)
    tok = jnp.floor((v + 1.0) / 2.0 * num_bins).astype(jnp.int32)
    tok = jnp.clip(tok, 0, num_bins - 1)
    return tok.reshape(*tok.shape[:-2], -1)


def tokens_to_actions(tokens: jax.Array, low: jax.Array, high: jax.Array, num_bins: int) -> jax.Array:
    """float[..., K, d] action chunks of tokens int32[..., K * d] through the bin centres."""
    d = low.shape[-1]
    c = bin_centres(num_bins)[jnp.asarray(tokens, jnp.int32)]
    c = c.reshape(*c.shape[:-1], -1, d)
    return unnormalise(c, low, high)


class BinnedChunkPolicy(NamedTuple):
    """A ChunkPolicy (API.md) pytree: MLP weights and the action bounds are array leaves.

    params: the ``policies.mlp`` parameter dict; action_low, action_high: float[d_act] (the
    normalisation bounds of the training actions); fine_index: int32[F] or None (no fine features). Shapes (K, d_act, bins) are implied by the parameter shapes.
    """

    params: dict
    action_low: jax.Array
    action_high: jax.Array
    fine_index: jax.Array | None = None  # int32[F]: obs entries also fed as tanh(x / 0.05) (policies.mlp)

    @property
    def num_bins(self) -> int:
        return int(self.params["b_bin"].shape[1])

    @property
    def num_slots(self) -> int:
        return int(self.params["b_bin"].shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.params["w_bin"].shape[0])

    @property
    def chunk_len(self) -> int:
        return self.num_slots // self.action_dim

    def logits(self, obs: jax.Array) -> jax.Array:
        """float[J, B] logits for obs float[obs_dim] (J = 24, B = 256 for the toy head)."""
        obs = jnp.asarray(obs)
        want = self.params["w1"].shape[0] - (0 if self.fine_index is None else self.fine_index.shape[0])
        if obs.shape != (want,):
            raise ValueError(f"obs: expected shape ({want},), got {obs.shape}")
        return mlp.apply(self.params, obs, self.fine_index)

    def decode(self, tokens: jax.Array) -> jax.Array:
        """float[K, d_act] actions of tokens int32[J]."""
        tokens = jnp.asarray(tokens)
        if tokens.shape != (self.num_slots,):
            raise ValueError(f"tokens: expected shape ({self.num_slots},), got {tokens.shape}")
        return tokens_to_actions(tokens, self.action_low, self.action_high, self.num_bins)

    def encode(self, actions: jax.Array) -> jax.Array:
        """int32[..., J] tokens of action chunks float[..., K, d_act]."""
        return actions_to_tokens(actions, self.action_low, self.action_high, self.num_bins)


def uniform_policy(like: BinnedChunkPolicy) -> BinnedChunkPolicy:
    """A policy with the same shapes whose logits are all zero (uniform over bins): a reference."""
    zeros = jax.tree.map(jnp.zeros_like, like.params)
    return like._replace(params=zeros)


def make_policy(params: dict, action_low, action_high, fine_index=()) -> BinnedChunkPolicy:
    """A BinnedChunkPolicy from its parts (arrays or lists). The bounds must be float[d_act] with
    low <= high, and the fine indices name entries of the observation (a ValueError naming the
    argument otherwise: JAX would clamp an index past the observation without a word)."""
    low, high = np.asarray(action_low, np.float32), np.asarray(action_high, np.float32)
    index = np.asarray(fine_index, np.int64).reshape(-1)
    d_act, obs_dim = params["w_bin"].shape[0], params["w1"].shape[0] - index.size
    for name, bound in (("action_low", low), ("action_high", high)):
        if bound.shape != (d_act,):
            raise ValueError(f"{name} must have shape ({d_act},) (the action dimension), got {bound.shape}")
    if np.any(low > high):
        raise ValueError(f"action_low must be <= action_high in every dimension, got {low} and {high}")
    if np.any((index < 0) | (index >= obs_dim)):
        raise ValueError(f"fine_index: entries must lie in [0, {obs_dim}) (the observation), got {index.tolist()}")
    return BinnedChunkPolicy(params=params, action_low=jnp.asarray(low), action_high=jnp.asarray(high),
                             fine_index=jnp.asarray(index, jnp.int32))
