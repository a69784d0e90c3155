"""The propagation limit of chunk-level Power-SMC and an ablation ladder up to the full sampler.

paper.md Appendix I: Power-SMC's cost is N x P chunk propagations, one batched policy forward,
tempered sampling and world step per chunk; weights, ESS and resampling are O(N) per chunk.
``limit_planner`` is exactly that and nothing else (a jitted ``lax.scan`` over the P chunks, ``vmap``
over the N particles; no weights, no ESS, no resampling, no genealogy). ``ladder_planner`` adds the
sampler's parts one at a time (``FEATURES``), so the report can say what each part costs; with every
feature on it recomputes what ``psmc.power_smc`` computes (policy-only target, systematic
resampling), from psmc's own building blocks.

Two token samplers (``sampler``):
- ``"icdf"``: psmc's own sampler, ``psmc.chunk_distribution.sample_tokens_and_log_prob`` (inverse
  CDF, one uniform per slot, the sampling normaliser reused for log q_beta); the limit's default,
  so psmc is measured against the bare propagations with the same sampler;
- ``"gumbel"``: ``jax.random.categorical`` (Gumbel-max: B uniforms per slot), what psmc used before,
  kept as a reference point.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from psmc import chunk_distribution as cd
from psmc.resampling import systematic_resample
from psmc.schedule import chunk_exponents, resample_checks, stage_reweighting
from psmc.smc import backtrack_plans, broadcast_state, take_particles
from psmc.weights import ess, log_evidence_increment, normalize

Array = jax.Array

# In ladder order: each rung adds one feature to the previous one.
FEATURES = ("log_probs", "sanitize", "weights", "resampling", "genealogy")
SAMPLERS = ("icdf", "gumbel")
CHEAP_VALIDITY = "cheap_validity"  # proposed replacement of "sanitize" (see cheap_valid)


def sample_slots(key: Array, logits: Array, sampler: str) -> tuple[Array, Array]:
    """(int32[N, J] tokens, float[N] chunk log pmf or zeros) for unnormalised logits float[N, J, B].

    One key per particle, as ``psmc.smc.propose_chunk`` draws them.
    """
    keys = jax.random.split(key, logits.shape[0])
    if sampler == "icdf":
        return jax.vmap(cd.sample_tokens_and_log_prob)(keys, logits)
    if sampler == "gumbel":
        tokens = jax.vmap(lambda k, z: jax.random.categorical(k, z, axis=-1))(keys, logits)
        return tokens.astype(jnp.int32), jnp.zeros(logits.shape[0])
    raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")


def cheap_valid(logits: Array) -> Array:
    """bool[N]: the particle's logits float[N, J, B] are usable (no NaN, no +inf, no empty slot).

    One max and one sum per slot instead of three full passes: NaN anywhere makes the sum NaN,
    +inf makes the max +inf, an all -inf slot makes the max -inf (and -inf bins alone are fine).
    """
    peak = jnp.max(logits, axis=-1)
    total = jnp.sum(logits, axis=-1)
    return jnp.all(jnp.isfinite(peak) & ~jnp.isnan(total), axis=-1)


def limit_planner(key: Array, policy: Any, world: Any, state0: Any, alpha: Array, *,
                  num_particles: int, horizon: int, ramp_chunks: int, sampler: str = "icdf"):
    """The N x P propagations alone: per chunk, N observations, N policy forwards, tempered
    sampling at the chunk's exponent a_m (Table A1 ramp) and N world steps. Returns tokens
    int32[P, N, J] and the final states (both needed, so nothing is dead code)."""
    exponents = chunk_exponents(alpha, horizon, ramp_chunks)[:-1]

    def chunk(states, xs):
        key_m, a_m = xs
        k_tok, k_world = jax.random.split(key_m)
        logits = jax.vmap(policy.logits)(jax.vmap(world.observe)(states))
        tokens, _ = sample_slots(k_tok, logits * a_m, sampler)
        actions = jax.vmap(policy.decode)(tokens)
        states, _ = jax.vmap(world.step)(states, actions, jax.random.split(k_world, num_particles))
        return states, tokens

    states, tokens = jax.lax.scan(chunk, broadcast_state(state0, num_particles),
                                  (jax.random.split(key, horizon), exponents))
    return tokens, states


def ladder_planner(key: Array, policy: Any, world: Any, state0: Any, alpha: Array, ess_threshold: Array, *,
                   num_particles: int, horizon: int, ramp_chunks: int, resample_every: int,
                   features: frozenset, sampler: str = "icdf"):
    """The limit plus the sampler parts named in ``features`` (subset of FEATURES, or
    CHEAP_VALIDITY in place of "sanitize"). With all of FEATURES but "sanitize" and sampler "icdf"
    this is psmc.power_smc's computation for target "policy" (Algorithm A1, paper.md 3.2 / A.6);
    psmc reads validity off the base logsumexp, which "log_probs" computes anyway."""
    unknown = set(features) - set(FEATURES) - {CHEAP_VALIDITY}
    if unknown:
        raise ValueError(f"features: unknown {sorted(unknown)}; expected some of {FEATURES + (CHEAP_VALIDITY,)}")
    f = features
    num = num_particles
    exponents = chunk_exponents(alpha, horizon, ramp_chunks)
    checks = resample_checks(horizon, resample_every)

    def chunk(carry, xs):
        states, log_w, log_score, log_z = carry
        key_m, a_now, a_next, check = xs
        k_prop, k_res = jax.random.split(key_m)
        k_tok, k_world = jax.random.split(k_prop)
        logits = jax.vmap(policy.logits)(jax.vmap(world.observe)(states))
        valid = jnp.ones((num,), bool)
        if "sanitize" in f:
            logits, valid = jax.vmap(cd.sanitize_logits)(logits)
        elif CHEAP_VALIDITY in f:
            valid = cheap_valid(logits)
        proposal = logits * a_now  # psmc samples from the tempered logits directly
        # CHEAP_VALIDITY leaves invalid logits in place: both samplers still return in-range
        # tokens for them, and the particle's weight is set to -inf below.
        tokens, log_q_beta = sample_slots(k_tok, proposal, sampler)
        actions = jax.vmap(policy.decode)(tokens)
        next_states, _ = jax.vmap(world.step)(states, actions, jax.random.split(k_world, num))
        if "log_probs" in f:  # as psmc.smc.propose_chunk: one logsumexp per slot for log q
            base_lse = jax.nn.logsumexp(logits, axis=-1)
            valid = valid & jnp.all(jnp.isfinite(base_lse), axis=-1)
            log_q = jnp.sum(cd.pick(logits, tokens) - base_lse, axis=-1)
            if sampler == "gumbel":
                log_q_beta = jax.vmap(cd.chunk_log_prob_of_logits)(proposal, tokens)
        else:
            log_q = log_q_beta = jnp.zeros((num,))
        if "weights" in f:
            inc = jnp.where(valid, a_now * log_q - log_q_beta, -jnp.inf)
            inc = jnp.where(jnp.isnan(inc) | (inc == jnp.inf), -jnp.inf, inc)
            log_score = log_score + jnp.where(valid & jnp.isfinite(log_q), log_q, -jnp.inf)
            new_w = log_w + inc + stage_reweighting(a_now, a_next, log_score)
            new_w = jnp.where(jnp.isnan(new_w), -jnp.inf, new_w)
            log_z = log_z + log_evidence_increment(new_w, log_w)
            ess_m = ess(new_w)
        else:
            new_w, ess_m = log_w, jnp.zeros(())
        do_resample = check & (ess_m < ess_threshold * num)
        idx = jnp.arange(num, dtype=jnp.int32)
        if "resampling" in f:
            def yes(_):
                i = systematic_resample(k_res, new_w, num)
                return i, take_particles(next_states, i), log_score[i], jnp.zeros_like(new_w)

            def no(_):
                return idx, next_states, log_score, new_w

            idx, next_states, log_score, new_w = jax.lax.cond(do_resample, yes, no, None)
        return (next_states, new_w, log_score, log_z), (tokens, idx, ess_m, do_resample)

    init = (broadcast_state(state0, num), jnp.zeros((num,)), jnp.zeros((num,)), jnp.zeros(()))
    xs = (jax.random.split(key, horizon), exponents[:-1], exponents[1:], checks)
    (states, log_w, _, log_z), (tokens, ancestors, ess_all, resampled) = jax.lax.scan(chunk, init, xs)
    plans = backtrack_plans(tokens, ancestors) if "genealogy" in f else tokens
    return plans, normalize(log_w), log_z, ess_all, resampled, states


def jit_limit(num_particles: int, horizon: int, ramp_chunks: int, sampler: str = "icdf"):
    """jax.jit of ``limit_planner`` with the static sizes bound; call as f(key, policy, world, s0, alpha)."""
    return jax.jit(functools.partial(limit_planner, num_particles=num_particles, horizon=horizon,
                                     ramp_chunks=ramp_chunks, sampler=sampler))


def jit_ladder(num_particles: int, horizon: int, ramp_chunks: int, resample_every: int,
               features, sampler: str = "icdf"):
    """jax.jit of ``ladder_planner``; call as f(key, policy, world, s0, alpha, ess_threshold)."""
    return jax.jit(functools.partial(ladder_planner, num_particles=num_particles, horizon=horizon,
                                     ramp_chunks=ramp_chunks, resample_every=resample_every,
                                     features=frozenset(features), sampler=sampler))
