"""The one check of a PRNG key argument, made at every psmc entry that takes a key (and by the worlds' ``reset``).

JAX's own error for a wrong key (``JAX encountered invalid PRNG key data ... Got 0``) does not say which
argument was wrong. It also comes from inside the sampler. This check reads only the key's shape and
dtype. That costs nothing at run time, because under ``jit`` it runs once per trace. Under ``vmap`` it
sees one key per example, so a batch of keys works as usual.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


@functools.lru_cache(maxsize=None)
def _raw_key_shape() -> tuple[int, ...]:
    """The shape of ``jax.random.PRNGKey(seed)``'s raw uint32 key data under the default PRNG implementation
    ((2,) for threefry)."""
    return tuple(jax.eval_shape(lambda: jax.random.PRNGKey(0)).shape)


def _is_one_key(shape: tuple, dtype: Any) -> bool:
    if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        return tuple(shape) == ()
    return np.dtype(dtype) == jnp.uint32 and tuple(shape) == _raw_key_shape()


def check_key(key: Any) -> None:
    """ValueError naming ``key`` unless it is one PRNG key: a typed key of shape ()
    (``jax.random.key(seed)``) or raw key data uint32[2] (``jax.random.PRNGKey(seed)``; the shape of the
    default implementation). Raised before any tracing of the sampler. For several keys, ``jax.vmap``
    over them."""
    shape, dtype = getattr(key, "shape", None), getattr(key, "dtype", None)
    if shape is None or dtype is None:
        got = f"{type(key).__name__} {key!r}"
    elif _is_one_key(shape, dtype):
        return
    else:
        got = f"{dtype}{list(shape)}"
    raise ValueError(f"key must be one PRNG key (jax.random.key(seed), or jax.random.PRNGKey(seed): "
                     f"uint32{list(_raw_key_shape())}), got {got}; for a batch of keys, jax.vmap over them")
