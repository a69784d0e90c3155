"""The binned MLP chunk head of ``policies.mlp`` ported to torch, and its bridge policy.

``TorchMLPHead(jax_policy)`` copies the weights of a ``policies.binned.BinnedChunkPolicy`` into a
torch module computing the same function (policies.mlp.apply: fine features, 3 GELU layers in
jax.nn.gelu's tanh form, the factored bin read-out; paper.md A.3 logits z_{m,j}(b | x_m)) with a
batch axis: ``forward(obs float[n, D]) -> logits float[n, J, B]``; ``decode(tokens long[n, J])``
is the bin-centre decoding of policies.binned in torch (used by the eager torch reference of
``bench perf``). The weights are registered buffers, so ``.to(device, dtype)`` moves and casts them.

``torch_mlp_policy(jax_policy)`` is that head behind ``policies.torch_bridge.TorchChunkPolicy``,
decoding with the JAX policy's own ``decode``: the same ChunkPolicy as ``jax_policy``, with logits
computed by torch (equal up to float32 rounding: XLA and torch sum the matmuls in different orders).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from policies.binned import BinnedChunkPolicy
from policies.mlp import FINE_SCALE
from policies.torch_bridge import PolicyDecode, TorchChunkPolicy


def _t(x, dtype) -> torch.Tensor:
    return torch.as_tensor(np.array(x), dtype=dtype)  # a writable copy


class TorchMLPHead(torch.nn.Module):
    """policies.mlp.apply (fine features included) + policies.binned decoding, in torch, batched.

    forward(obs float[N, D]) -> logits float[N, J, B]; decode(tokens long[N, J]) -> float[N, K, d].
    """

    def __init__(self, jax_policy: BinnedChunkPolicy):
        super().__init__()
        for name in ("w1", "b1", "w2", "b2", "w_slot", "b_slot", "w_bin", "b_bin"):
            self.register_buffer(name, _t(jax_policy.params[name], torch.float32))
        fine = jax_policy.fine_index
        self.register_buffer("fine_index", _t(np.zeros(0) if fine is None else fine, torch.int64))
        self.register_buffer("low", _t(jax_policy.action_low, torch.float32))
        self.register_buffer("high", _t(jax_policy.action_high, torch.float32))
        self.num_slots, self.num_bins = self.b_bin.shape
        self.action_dim, self.slot_embed = self.w_bin.shape[0], self.w_bin.shape[1]
        centres = -1.0 + (torch.arange(self.num_bins, dtype=torch.float32) + 0.5) * (2.0 / self.num_bins)
        self.register_buffer("centres", centres)  # policies.binned.bin_centres

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        n = obs.shape[0]
        if self.fine_index.shape[0]:  # policies.mlp.fine_features
            obs = torch.cat([obs, torch.tanh(obs[:, self.fine_index] / FINE_SCALE)], dim=-1)
        h = F.gelu(obs @ self.w1 + self.b1, approximate="tanh")  # jax.nn.gelu's default form
        h = F.gelu(h @ self.w2 + self.b2, approximate="tanh")
        e = F.gelu(h @ self.w_slot + self.b_slot, approximate="tanh")
        e = e.reshape(n, self.num_slots // self.action_dim, self.action_dim, self.slot_embed)
        logits = torch.einsum("nkde,deb->nkdb", e, self.w_bin).reshape(n, self.num_slots, self.num_bins)
        return logits + self.b_bin

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        c = self.centres[tokens].reshape(tokens.shape[0], -1, self.action_dim)
        return (c + 1.0) / 2.0 * (self.high - self.low) + self.low


def torch_mlp_policy(jax_policy: BinnedChunkPolicy, *, device=None, dtype: torch.dtype = torch.float32) -> TorchChunkPolicy:
    """``jax_policy``'s head in torch (on ``device``, in ``dtype``) behind the torch bridge.

    Decoding is ``jax_policy.decode`` itself (``PolicyDecode``: the JAX policy is a pytree child, so
    its bounds are traced leaves), so the two policies differ only in who computes the logits.
    """
    head = TorchMLPHead(jax_policy).to(device=device or "cpu", dtype=dtype)
    return TorchChunkPolicy(head, slots=jax_policy.num_slots, bins=jax_policy.num_bins,
                            decode=PolicyDecode(jax_policy))
