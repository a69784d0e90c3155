"""The propagation limit of chunk-level Power-SMC and a ladder of psmc's own pieces up to the full sampler.

paper.md Appendix I: Power-SMC's cost is N x P chunk propagations, one batched policy forward,
tempered sampling and world step per chunk; weights, ESS and resampling are O(N) per chunk.
Every rung is built from psmc itself, so the ladder measures the code that runs:

- ``limit``: a ``lax.scan`` over the P chunks of ``psmc.smc.propose_chunk`` at the chunk's exponent
  (Table A1 ramp), keeping only the tokens and the states: N observations, N policy forwards,
  psmc's inverse-CDF sampler and N world steps; XLA drops the unused log q;
- ``log_q``: the same, with log q and log q_beta consumed;
- ``weights``: ``psmc.smc.run_chunks`` (the scan of ``psmc.smc.step``) with ``ess_threshold = 0``:
  weights, ramp reweighting, ESS and evidence, never resampling;
- ``resampling``: ``psmc.smc.run_chunks`` with the configuration as given;
- ``psmc.power_smc`` itself adds the genealogy (``backtrack_plans``) and the outputs.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from psmc.config import PowerSMCConfig
from psmc.schedule import chunk_exponents
from psmc.smc import broadcast_state, propose_chunk, run_chunks

Array = jax.Array

RUNGS = ("limit", "log_q", "weights", "resampling")


def propagations(key: Array, policy: Any, world: Any, state0: Any, config: PowerSMCConfig, *,
                 with_log_q: bool = False):
    """The N x P propagations of ``config`` alone. Returns tokens int32[P, N, J], the final states and
    float[N] sum over chunks of log q + log q_beta (zeros unless ``with_log_q``)."""
    num = config.num_particles
    exponents = chunk_exponents(config.alpha, config.horizon, config.ramp_chunks)[:-1]

    def chunk(carry, xs):
        states, total = carry
        key_m, a_m = xs
        tokens, log_q, log_q_beta, _, states, _ = propose_chunk(key_m, policy, world, states, a_m, config.top_k)
        if with_log_q:
            total = total + log_q + log_q_beta
        return (states, total), tokens

    (states, total), tokens = jax.lax.scan(chunk, (broadcast_state(state0, num), jnp.zeros((num,))),
                                           (jax.random.split(key, config.horizon), exponents))
    return tokens, states, total


def rung_planner(key: Array, policy: Any, world: Any, state0: Any, config: PowerSMCConfig, *, rung: str):
    """The rung ``rung`` (one of RUNGS) of the ladder, called like ``psmc.power_smc``."""
    if rung == "limit":
        return propagations(key, policy, world, state0, config)[:2]
    if rung == "log_q":
        return propagations(key, policy, world, state0, config, with_log_q=True)
    if rung == "weights":
        return run_chunks(key, policy, world, state0, dataclasses.replace(config, ess_threshold=0.0))
    if rung == "resampling":
        return run_chunks(key, policy, world, state0, config)
    raise ValueError(f"rung must be one of {RUNGS}, got {rung!r}")


def jit_rung(rung: str):
    """jax.jit of ``rung_planner`` for one rung; call as f(key, policy, world, s0, config) (config traced
    as in ``jax.jit(psmc.power_smc)``: a new alpha does not recompile)."""
    if rung not in RUNGS:
        raise ValueError(f"rung must be one of {RUNGS}, got {rung!r}")
    return jax.jit(functools.partial(rung_planner, rung=rung))
