"""``bench perf`` section ``torch_bridge``: what the torch policy bridge costs per chunk at N = 64.

Same toy world, weights, particles, keys and schedule for both policies: the JAX-native binned MLP
head (``policies.binned``) and its torch port (``policies.torch_mlp.torch_mlp_policy``) behind
``policies.torch_bridge.TorchChunkPolicy``. Measured, interleaved, warm (bench.perf.timing):

  jax_logits      jit(vmap(policy.logits)) of N observations, JAX head
  bridge_logits   the same through the bridge (pure_callback: DLPack in, one torch forward, float32 out)
  torch_forward   the torch module alone on a torch batch under inference_mode (no JAX)
  psmc_jax        jit(psmc.power_smc), N particles x P chunks, JAX head
  psmc_bridge     the same with the bridge (one torch forward of batch N per chunk, counted)
  tiny_openvla    the tiny OpenVLA-OFT stand-in's forward through the bridge at batch N (56 x 256 logits)

Per chunk: bridge overhead = (psmc_bridge - psmc_jax) / P; crossing cost = bridge_logits - torch_forward.
"""
from __future__ import annotations

from typing import Any

import jax
import numpy as np

import psmc
from bench.perf import timing as pt

_batched_logits = jax.jit(lambda pl, o: jax.vmap(pl.logits)(o))  # the logits of a batch of observations


def measure(env: dict[str, Any]) -> dict:
    import torch

    from policies.torch_bridge import PolicyDecode, TorchChunkPolicy
    from policies.torch_mlp import TorchMLPHead

    prof, world, s0, pol = env.profile, env.world, env.state0, env.policy
    n = prof.particles_n
    p = prof.horizon
    cfg = psmc.PowerSMCConfig(num_particles=n, horizon=p)  # Table A1 (the config's defaults) at these sizes
    calls = []

    class Counted(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, obs):
            calls.append(int(obs.shape[0]))
            return self.inner(obs)

    head = TorchMLPHead(pol)
    bridge = TorchChunkPolicy(Counted(head), slots=pol.num_slots, bins=pol.num_bins, decode=PolicyDecode(pol))
    states = psmc.smc.broadcast_state(s0, n)
    obs = jax.jit(jax.vmap(world.observe))(states)
    obs_torch = torch.from_numpy(np.array(obs))
    key = jax.random.key(31)

    logits_jax, _ = pt.compile_and_warm(_batched_logits, pol, obs)
    logits_bridge, _ = pt.compile_and_warm(_batched_logits, bridge, obs)
    plan_jax, _ = pt.compile_and_warm(jax.jit(psmc.power_smc), key, pol, world, s0, cfg)
    plan_bridge, _ = pt.compile_and_warm(jax.jit(psmc.power_smc), key, bridge, world, s0, cfg)

    def torch_forward():
        with torch.inference_mode():
            return head(obs_torch)

    calls.clear()
    out_b = pt.block(plan_bridge(key, bridge, world, s0, cfg))
    calls_per_plan = list(calls)
    out_j = plan_jax(key, pol, world, s0, cfg)
    same_plan = bool(np.array_equal(np.asarray(out_b.tokens), np.asarray(out_j.tokens)))
    z_j = np.asarray(logits_jax(pol, obs))
    z_b = np.asarray(logits_bridge(bridge, obs))
    parity = float(np.max(np.abs(z_b - z_j)) / max(1.0, float(np.max(np.abs(z_j)))))

    cands = {"jax_logits": lambda: logits_jax(pol, obs), "bridge_logits": lambda: logits_bridge(bridge, obs),
             "torch_forward": torch_forward, "psmc_jax": lambda: plan_jax(key, pol, world, s0, cfg),
             "psmc_bridge": lambda: plan_bridge(key, bridge, world, s0, cfg)}
    tiny = _tiny_openvla(n)
    if tiny is not None:
        cands["tiny_openvla"] = tiny
    times = pt.interleaved(cands, prof.rounds, budget_s=2 * prof.section_budget_s)
    med = {k: pt.median(v) for k, v in times.items()}
    return {
        "num_particles": n, "horizon": p, "times": {k: pt.summary(v) for k, v in times.items()},
        "bridge_overhead_per_chunk_ms": (med["psmc_bridge"] - med["psmc_jax"]) / p * 1e3,
        "psmc_bridge_over_jax": pt.median_ratio(times["psmc_bridge"], times["psmc_jax"]),
        "crossing_ms": (med["bridge_logits"] - med["torch_forward"]) * 1e3,
        "torch_calls_per_plan": calls_per_plan, "same_plan_as_jax": same_plan,
        "max_logit_difference_relative": parity, "torch_threads": torch.get_num_threads(),
        "torch_version": torch.__version__, "load_average": pt.load_average(),
    }


def _tiny_openvla(n: int):
    """A warm callable: the tiny OpenVLA stand-in's logits for n observations through the bridge
    (None when transformers is missing)."""
    from policies.openvla import tiny_openvla_policy

    try:
        pol = tiny_openvla_policy(14)
    except ImportError:  # transformers is the `torch` extra
        return None
    obs = jax.random.normal(jax.random.key(0), (n, 14))
    f, _ = pt.compile_and_warm(_batched_logits, pol, obs)
    return lambda: f(pol, obs)
