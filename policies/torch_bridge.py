"""A torch chunk policy behind the ChunkPolicy protocol: ``TorchChunkPolicy(forward, *, slots, bins, decode)``.

``forward`` is any torch callable ``obs: Tensor[n, ...] -> logits: Tensor[n, J, B]`` (the pre-softmax
logits z_{m,j}(b | x_m) of paper.md A.3 for the J = K * d_act token slots over B bins, one row per
observation); ``decode`` is a JAX function ``tokens int32[J] -> actions`` (what the world consumes).
The result is a ChunkPolicy (psmc.protocols): psmc's ``power_smc``, ``mh_plan`` and ``sample_chunk``
use it unchanged, under ``jit`` and ``vmap``.

How the call crosses into torch:

* ``logits`` is a ``jax.pure_callback`` with ``vmap_method="broadcast_all"``: under ``jax.vmap`` over
  N particles (how psmc calls it) the callback runs ONCE with the whole batch, so one chunk of
  Power-SMC is one torch forward of batch N (nested vmaps are flattened into one batch too).
* JAX hands the callback host (CPU) arrays; they enter torch by DLPack (``torch.from_dlpack``,
  zero-copy on the CPU) and are moved to the module's own device and cast to its floating dtype
  (float32, bfloat16, ...) only when those differ. The logits come back as float32, by DLPack
  (``np.from_dlpack``) from a CPU tensor, through ``.cpu()`` from an accelerator.
  The input tensor shares JAX's buffer: ``forward`` must not write into it.
* torch runs under ``torch.inference_mode()``; no autograd graph is built (no JAX gradients
  either: a pure callback has no JVP).
* A forward that returns another shape than [n, J, B] raises a ValueError naming the expected
  [J, B] (under ``jit`` it surfaces as a ``JaxRuntimeError`` carrying that message). NaN / inf
  logits pass through unchanged, so psmc treats them exactly as NaN logits from a JAX policy (the
  particle's weight is -inf; see psmc.chunk_distribution.sanitize_logits).

What "the module is static" implies: the torch module (and its weights) is referenced by the pytree's
static part (compared by identity), never traced. ``jax.jit`` compiles once per policy object;
changing the module's weights in place is NOT seen by an already compiled program's shape checks
but IS used by the next call (the callback reads the live module), and a new module means a new
policy object and a new compile. Prefer building a new ``TorchChunkPolicy`` for new weights.
``decode`` is a pytree child when it is a pytree with array leaves (e.g. ``jax.tree_util.Partial``
or a registered dataclass holding un-normalisation bounds: its arrays are traced, new values never
recompile), and static (by identity) when it is a plain function.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import torch


class _ByIdentity:
    """A static pytree field compared and hashed by identity, with a repr free of addresses (so
    str(treedef), which bench fingerprints read, is the same in every process)."""

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other):
        return isinstance(other, _ByIdentity) and other.obj is self.obj

    def __hash__(self):
        return id(self.obj)

    def __repr__(self):
        return f"<{type(self.obj).__name__}>"


def _module_device_dtype(forward, device, dtype) -> tuple[torch.device, torch.dtype | None]:
    """The device and floating dtype of ``forward``'s first floating parameter or buffer (CPU,
    float32 when it has none), unless given."""
    tensors = []
    if isinstance(forward, torch.nn.Module):
        tensors = [t for t in list(forward.parameters()) + list(forward.buffers()) if t.is_floating_point()]
    if device is None:
        device = tensors[0].device if tensors else torch.device("cpu")
    if dtype is None:
        dtype = tensors[0].dtype if tensors else torch.float32
    return torch.device(device), dtype


def _to_torch(x, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """A host array as a torch tensor on ``device``: DLPack (zero-copy), then a move / float cast if needed."""
    arr = x if hasattr(x, "__dlpack__") else np.asarray(x)
    try:
        t = torch.from_dlpack(arr)
    except (TypeError, RuntimeError, BufferError):  # e.g. a dtype DLPack cannot carry: go through NumPy
        t = torch.from_numpy(np.array(arr))
    if t.is_floating_point() and t.dtype != dtype:
        t = t.to(device=device, dtype=dtype)
    elif t.device != device:
        t = t.to(device)
    return t


def _to_host_float32(t: torch.Tensor) -> np.ndarray:
    """float32 NumPy logits from a torch tensor: DLPack from a CPU tensor, ``.cpu()`` from elsewhere."""
    t = t.detach().to(torch.float32)
    if t.device.type != "cpu":
        t = t.cpu()
    t = t.contiguous()
    try:
        return np.from_dlpack(t)
    except (TypeError, RuntimeError, BufferError):
        return t.numpy()


@functools.partial(jax.tree_util.register_dataclass, data_fields=["policy"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class PolicyDecode:
    """The ``decode`` of a JAX ChunkPolicy pytree as a pytree callable: tokens int32[J] -> actions.

    For a torch port of a JAX policy: ``TorchChunkPolicy(head, ..., decode=PolicyDecode(jax_policy))``
    decodes exactly as ``jax_policy`` does, with its bounds as traced leaves.
    """

    policy: Any

    def __call__(self, tokens):
        return self.policy.decode(tokens)


@jax.tree_util.register_pytree_node_class
class TorchChunkPolicy:
    """A ChunkPolicy (API.md) whose logits come from a torch module (one forward per batch).

    forward: torch callable obs Tensor[n, *obs_shape] (or a pytree of such tensors, the structure of
        the JAX observation) -> logits Tensor[n, slots, bins] (any floating dtype).
    slots, bins: J and B of the logits (static ints).
    decode: JAX function tokens int32[slots] -> actions (e.g. float[K, d_act]).
    device, dtype: where and in which floating dtype ``forward`` runs (default: those of its first
        floating parameter or buffer; CPU / float32 for a module without any).
    """

    def __init__(self, forward: Callable, *, slots: int, bins: int, decode: Callable,
                 device: Any = None, dtype: torch.dtype | None = None):
        if not callable(forward):
            raise ValueError(f"forward: expected a torch callable obs[n, ...] -> logits[n, slots, bins], "
                             f"got {type(forward).__name__}")
        if not callable(decode):
            raise ValueError(f"decode: expected a JAX function tokens int32[slots] -> actions, "
                             f"got {type(decode).__name__}")
        for name, value in (("slots", slots), ("bins", bins)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}: expected a positive int, got {value!r}")
        if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype: expected a floating torch.dtype (torch.float32, torch.bfloat16, ...), got {dtype!r}")
        self.forward = forward
        self.slots, self.bins = int(slots), int(bins)
        self.device, self.dtype = _module_device_dtype(forward, device, dtype)
        self._decode = decode

    # ---- pytree: decode's arrays (if any) are children; the module and the numbers are static
    def _decode_is_static(self) -> bool:
        leaves = jax.tree_util.tree_leaves(self._decode)
        return len(leaves) == 1 and leaves[0] is self._decode

    def tree_flatten(self):
        static_decode = self._decode_is_static()
        children = () if static_decode else (self._decode,)
        aux = (_ByIdentity(self.forward), self.slots, self.bins, str(self.device), self.dtype,
               _ByIdentity(self._decode) if static_decode else None)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)  # no validation: children may be tracers or placeholders
        forward, obj.slots, obj.bins, device, obj.dtype, static_decode = aux
        obj.forward, obj.device = forward.obj, torch.device(device)
        obj._decode = static_decode.obj if static_decode is not None else children[0]
        return obj

    def __repr__(self):
        return (f"TorchChunkPolicy({type(self.forward).__name__}, slots={self.slots}, bins={self.bins}, "
                f"device={self.device}, dtype={self.dtype})")

    # ---- the ChunkPolicy protocol
    def logits(self, obs) -> jax.Array:
        """float32[J, B] logits of one observation (a batch under vmap: one torch call for all)."""
        obs = jax.tree_util.tree_map(jnp.asarray, obs)
        leaves = jax.tree_util.tree_leaves(obs)
        if not leaves:
            raise ValueError("obs: expected an array (or a pytree of arrays), got an empty pytree")
        core_ndims = [leaf.ndim for leaf in leaves]
        out_shape = jax.ShapeDtypeStruct((self.slots, self.bins), jnp.float32)

        def host(obs_batch):
            return self._host_logits(obs_batch, core_ndims)

        if not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            return jnp.asarray(host(obs))  # eager call: a plain ValueError on a wrong shape
        return jax.pure_callback(host, out_shape, obs, vmap_method="broadcast_all")

    def decode(self, tokens: jax.Array) -> Any:
        """actions of tokens int32[J] (the JAX ``decode`` given at construction)."""
        tokens = jnp.asarray(tokens)
        if tokens.shape != (self.slots,):
            raise ValueError(f"tokens: expected shape ({self.slots},), got {tokens.shape}")
        return self._decode(tokens)

    # ---- host side
    def _host_logits(self, obs_batch, core_ndims: list[int]) -> np.ndarray:
        """obs (leaves with leading batch dims, or none) -> float32 logits [*batch, J, B], one forward."""
        leaves, treedef = jax.tree_util.tree_flatten(obs_batch)
        first = leaves[0]
        batch_shape = tuple(first.shape[:first.ndim - core_ndims[0]])
        n = math.prod(batch_shape)
        flat = []
        for leaf, core in zip(leaves, core_ndims):
            if tuple(leaf.shape[:leaf.ndim - core]) != batch_shape:
                raise ValueError(f"obs: leaves disagree on the batch shape ({leaf.shape} vs {batch_shape})")
            t = _to_torch(leaf, self.device, self.dtype)
            flat.append(t.reshape((n,) + tuple(t.shape[t.ndim - core:])))
        with torch.inference_mode():
            out = self.forward(jax.tree_util.tree_unflatten(treedef, flat))
        if not isinstance(out, torch.Tensor):
            raise ValueError(f"forward: expected a torch.Tensor of logits [n, J, B] = [{n}, {self.slots}, "
                             f"{self.bins}], got {type(out).__name__}")
        if tuple(out.shape) != (n, self.slots, self.bins):
            raise ValueError(f"forward returned logits of shape {tuple(out.shape)} for a batch of {n} "
                             f"observations; expected [n, J, B] = [{n}, {self.slots}, {self.bins}] "
                             f"(per observation float[J, B] with J = slots = {self.slots}, B = bins = {self.bins})")
        return _to_host_float32(out).reshape(batch_shape + (self.slots, self.bins))
