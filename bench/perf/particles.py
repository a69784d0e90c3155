"""Chunk-level Power-SMC written as a Feynman-Kac model of the ``particles`` library (PyPI).

This is how a user of a general SMC library would write the chunk planner (paper.md 3.2, A.6):
a ``particles.FeynmanKac`` subclass with ``M0`` / ``M`` (extend every particle by one chunk) and
``logG`` (the incremental log weight), run by ``particles.SMC`` with systematic resampling. The
per-chunk work (observe, policy forward, tempered sampling, world step, log-probabilities) is one
jitted JAX call batched over the N particles (the same policy weights and world as psmc); the
library holds the particles in numpy, indexes them at resampling, and runs the loop in Python.

A particle at time t carries the world state after chunk t, its whole token path so far (the
library copies it at resampling), its accumulated base log-probability ``log_score`` (for the
exact ramp reweighting) and the incremental log weight of its last chunk. The resampling checks
follow psmc's schedule: ESS checked after chunks m + 1 = D, 2D, ... (``time_to_resample``).
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import particles

from psmc.schedule import chunk_exponents


class ChunkParticles:
    """N particles as a dict of numpy arrays with a leading particle axis; ``X[A]`` gathers."""

    def __init__(self, arrays: dict[str, np.ndarray]):
        self.arrays = arrays

    def __getitem__(self, idx) -> "ChunkParticles":
        return ChunkParticles({k: v[idx] for k, v in self.arrays.items()})

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))


def _chunk_step(key, policy, world, states, exponent):
    """One chunk for N particles: tokens int32[N, J], log q float[N], log q_beta float[N], next states."""
    num = jax.tree_util.tree_leaves(states)[0].shape[0]
    k_tok, k_world = jax.random.split(key)
    logits = jax.vmap(policy.logits)(jax.vmap(world.observe)(states))
    base = jax.nn.log_softmax(logits, axis=-1)
    proposal = jax.nn.log_softmax(logits * exponent, axis=-1)
    tokens = jax.random.categorical(k_tok, proposal, axis=-1).astype(jnp.int32)
    pick = lambda lp: jnp.sum(jnp.take_along_axis(lp, tokens[..., None], axis=-1)[..., 0], axis=-1)  # noqa: E731
    next_states, _ = jax.vmap(world.step)(states, jax.vmap(policy.decode)(tokens), jax.random.split(k_world, num))
    return tokens, pick(base), pick(proposal), next_states


_jitted_chunk_step = jax.jit(_chunk_step)


class TorchChunkStep:
    """The per-chunk work in eager torch (bench.perf.torch_reference's policy and world ports), for a
    particles model whose world/policy step is not JAX. States are kept as numpy arrays named by
    ``TorchToyWorld.FIELDS``; call as step(t, exponent, arrays) -> (tokens, log q, log q_beta, arrays)."""

    def __init__(self, jax_policy, jax_world):
        from bench.perf import torch_reference as tr
        from policies.torch_mlp import TorchMLPHead

        self.tr = tr
        self.policy, self.world = TorchMLPHead(jax_policy), tr.TorchToyWorld(jax_world)

    def initial(self, jax_state, num: int) -> dict:
        s0 = self.tr.TorchToyWorld.state_from_jax(jax_state)
        return {k: v.numpy() for k, v in self.tr.broadcast_states(s0, num).items()}

    def __call__(self, exponent: float, arrays: dict):
        import torch

        with torch.no_grad():
            states = {k: torch.from_numpy(np.ascontiguousarray(arrays[k])) for k in self.tr.TorchToyWorld.FIELDS}
            logits = self.policy(self.world.observe(states))
            tokens = torch.distributions.Categorical(logits=logits * exponent).sample()
            inc, log_q, log_q_beta = self.tr.incremental_log_weight(logits, tokens, exponent)
            nxt, _ = self.world.step(states, self.policy.decode(tokens))
        return (tokens.numpy(), log_q.double().numpy(), log_q_beta.double().numpy(),
                {k: v.numpy() for k, v in nxt.items()})


class PowerSMCModel(particles.FeynmanKac):
    """Algorithm A1 (target "policy") as a Feynman-Kac model; T = horizon chunks."""

    def __init__(self, key, policy: Any, world: Any, state0: Any, config, torch_step: TorchChunkStep | None = None):
        super().__init__(T=config.horizon)
        self.torch_step = torch_step
        self.key, self.policy, self.world, self.state0 = key, policy, world, state0
        self.treedef = jax.tree_util.tree_structure(state0)
        self.exponents = np.asarray(chunk_exponents(float(config.alpha), config.horizon, config.ramp_chunks),
                                    dtype=np.float64)
        self.ess_threshold, self.resample_every = float(config.ess_threshold), int(config.resample_every)

    def _extend(self, t: int, xp: ChunkParticles) -> ChunkParticles:
        a = xp.arrays
        if self.torch_step is not None:
            tokens, log_q, log_q_beta, out = self.torch_step(float(self.exponents[t]), a)
        else:
            leaves = [jnp.asarray(a[f"state{i}"]) for i in range(self.treedef.num_leaves)]
            states = jax.tree_util.tree_unflatten(self.treedef, leaves)
            tokens, log_q, log_q_beta, nxt = _jitted_chunk_step(jax.random.fold_in(self.key, t), self.policy,
                                                                self.world, states, np.float32(self.exponents[t]))
            tokens = np.asarray(tokens)
            log_q, log_q_beta = np.asarray(log_q, np.float64), np.asarray(log_q_beta, np.float64)
            out = {f"state{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(nxt))}
        path = a.get("tokens")
        out["tokens"] = tokens[:, None] if path is None else np.concatenate([path, tokens[:, None]], axis=1)
        out["log_score"] = a.get("log_score", 0.0) + log_q
        out["increment"] = self.exponents[t] * log_q - log_q_beta
        return ChunkParticles(out)

    def M0(self, N):  # noqa: N802 - the library's name
        if self.torch_step is not None:
            start = self.torch_step.initial(self.state0, N)
        else:
            start = {f"state{i}": np.broadcast_to(np.asarray(x), (N,) + np.shape(x)).copy()
                     for i, x in enumerate(jax.tree_util.tree_leaves(self.state0))}
        return self._extend(0, ChunkParticles(start))

    def M(self, t, xp):  # noqa: N802
        return self._extend(t, xp)

    def logG(self, t, xp, x):  # noqa: N802
        # q^a / q_beta, then the exact ramp reweighting (a_{t+1} - a_t) * log_score of A.6
        return x.arrays["increment"] + (self.exponents[t + 1] - self.exponents[t]) * x.arrays["log_score"]

    def time_to_resample(self, smc):
        # at iteration t the weights include chunks 0..t-1, i.e. the check after chunk m + 1 = t
        return smc.t % self.resample_every == 0 and smc.aux.ESS < smc.N * self.ess_threshold


def particles_power_smc(key, policy, world, state0, config, torch_step: TorchChunkStep | None = None) -> dict:
    """Runs ``particles.SMC`` on PowerSMCModel at ``config``'s N, P, alpha, kappa, ramp and ESS-check
    interval (a ``psmc.PowerSMCConfig``). The library's resampling draws from numpy's global RNG
    (``np.random.seed``). ``torch_step`` swaps the jitted JAX chunk step for an eager torch one
    (toy world only). Returns tokens int32[N, P, J], log_weights float[N] (normalised),
    log_evidence (the library's logLt), resampled flags as the library records them."""
    model = PowerSMCModel(key, policy, world, state0, config, torch_step)
    smc = particles.SMC(fk=model, N=config.num_particles, resampling="systematic", store_history=False,
                        collect=None, verbose=False)
    smc.run()
    lw = smc.wgts.lw
    return {"tokens": smc.X.arrays["tokens"], "log_weights": lw - np.logaddexp.reduce(lw),
            "log_evidence": float(smc.logLt), "resampled": list(smc.summaries.rs_flags)}


def library_version() -> str:
    return getattr(particles, "__version__", "unknown")
