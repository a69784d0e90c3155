"""The MLP chunk head in pure JAX: observation -> logits over bins for every token slot.

Architecture (obs float[D] -> logits float[J, B], J = K * d_act slots, B bins):

    h1 = gelu(obs @ w1 + b1)                       # [H]
    h2 = gelu(h1 @ w2 + b2)                        # [H]
    e  = gelu(h2 @ w_slot + b_slot).reshape(J, E)  # one E-dim embedding per slot
    logits[j] = e[j] @ w_bin[j % d_act] + b_bin[j] # a bin read-out shared by the K time steps of
                                                   # each action dimension, plus a per-slot bias

The factored read-out keeps the head small (the bin layer is E x B per action dimension instead
of H x J*B) so that training and the N x P planner forwards stay cheap on a CPU.
Parameters are a plain dict of arrays (a pytree); ``init`` is deterministic for a key.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


FINE_SCALE = 0.05


class MLPConfig(NamedTuple):
    obs_dim: int = 52
    fine_index: tuple = ()  # observation entries that also enter as tanh(x / FINE_SCALE)
    hidden: int = 256
    slot_embed: int = 32
    chunk_len: int = 8
    action_dim: int = 3
    num_bins: int = 256

    @property
    def num_slots(self) -> int:
        return self.chunk_len * self.action_dim


def _dense(key, fan_in, fan_out):
    return jax.random.normal(key, (fan_in, fan_out), jnp.float32) / jnp.sqrt(fan_in)


def init(key: jax.Array, config: MLPConfig) -> dict[str, jax.Array]:
    """Parameters of the chunk head (a dict pytree) for ``config``."""
    for field in ("obs_dim", "hidden", "slot_embed", "chunk_len", "action_dim", "num_bins"):
        v = getattr(config, field)
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"config.{field}: expected a positive int, got {v!r}")
    bad = [i for i in config.fine_index if not hasattr(i, "__index__") or not 0 <= i < config.obs_dim]
    if bad:  # an index past obs_dim would be clamped by JAX's gather, silently reading another entry
        raise ValueError(f"config.fine_index: entries must be ints in [0, obs_dim={config.obs_dim}), got {bad}")
    k = jax.random.split(key, 4)
    J, E, H = config.num_slots, config.slot_embed, config.hidden
    F = len(config.fine_index)
    return {
        "w1": _dense(k[0], config.obs_dim + F, H),
        "b1": jnp.zeros(H),
        "w2": _dense(k[1], H, H),
        "b2": jnp.zeros(H),
        "w_slot": _dense(k[2], H, J * E),
        "b_slot": jnp.zeros(J * E),
        "w_bin": jax.vmap(lambda kk: _dense(kk, E, config.num_bins))(jax.random.split(k[3], config.action_dim)),
        "b_bin": jnp.zeros((J, config.num_bins)),
    }


def fine_features(obs: jax.Array, fine_index: jax.Array, fine_scale: float) -> jax.Array:
    """obs float[D] -> float[D + F]: obs with tanh(obs[fine_index] / fine_scale) appended (fine-scale
    copies of the relative-position features, so small offsets are visible to the first layer)."""
    if fine_index.shape[0] == 0:
        return obs
    return jnp.concatenate([obs, jnp.tanh(obs[fine_index] / fine_scale)])


def apply(params: dict[str, jax.Array], obs: jax.Array, fine_index: jax.Array | None = None) -> jax.Array:
    """logits float[J, B] for one observation float[D] (vmap for batches). With ``fine_index``
    (int32[F]) the input is first expanded to float[D + F] by :func:`fine_features`."""
    obs = jnp.asarray(obs, jnp.float32)
    if fine_index is not None:
        obs = fine_features(obs, fine_index, FINE_SCALE)
    J, B = params["b_bin"].shape
    d_act, E, _ = params["w_bin"].shape
    h = jax.nn.gelu(obs @ params["w1"] + params["b1"])
    h = jax.nn.gelu(h @ params["w2"] + params["b2"])
    e = jax.nn.gelu(h @ params["w_slot"] + params["b_slot"]).reshape(J // d_act, d_act, E)
    logits = jnp.einsum("kde,deb->kdb", e, params["w_bin"]).reshape(J, B)
    return logits + params["b_bin"]
