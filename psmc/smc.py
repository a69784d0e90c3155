"""Chunk-level Power-SMC, Algorithm A1 of paper.md (sections 3.2, A.2, A.6, C).

Particles are imagined action-chunk rollouts. At chunk m every particle samples A_m from the
tempered chunk policy q_{theta, 1/a_m}, rolls the world one chunk, and multiplies its weight by

    q(A_m | x_m)^{a_m} / q_{1/a_m}(A_m | x_m)                         (target "policy", 3.2)
    q(A_m | x_m)^{a_m} / q_{1/a_m}(A_m | x_m) * T_m(xi_m)^{a_m - 1}   (target "full", A.2)

then the exact ramp reweighting of A.6 is applied, the ESS is checked on the schedule, and the
population is resampled (systematically) when ESS < kappa * N. As in BlackJAX's SMC, ``init``
builds the population (``SMCState``, what carries), ``step`` advances it by one chunk and returns the
chunk's diagnostics apart (``ChunkInfo``), and ``power_smc`` is a ``lax.scan`` of ``step`` over the
chunks (``vmap`` over particles inside) followed by the genealogy. Tokens are stored per chunk with
the resampling ancestors and the full ancestral plans are recovered at the end by one backward pass
over the genealogy (no copying of token histories at each resampling).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

import psmc.chunk_distribution as cd
from psmc._tree import broadcast_state, take_particles
from psmc.config import PowerSMCConfig, check_traced_scalars
from psmc.keys import check_key
from psmc.protocols import check_protocols, check_state, segment_log_prob, step_world
from psmc.resampling import RESAMPLERS
from psmc.schedule import adaptive_next_exponent, chunk_exponents, resample_checks, stage_reweighting
from psmc.weights import all_invalid, ess, logsumexp, normalize

Array = jax.Array


class SMCState(NamedTuple):
    """What carries from one chunk to the next (N particles)."""

    world_states: Any  # pytree, leading axis N: boundary states s_m of the particles
    log_weights: Array  # float[N], unnormalised, relative to the last resampling
    log_weights_sum: Array  # float[], logsumexp(log_weights) (log N right after a resampling)
    log_score: Array  # float[N], sum_j log q(A_j | x_j) (+ log T_j for "full") along the ancestral path
    log_evidence: Array  # float[], log Z estimate accumulated so far
    degenerate: Array  # bool[], every weight was -inf/NaN at some chunk
    exponent: Array  # float[], a_m: the stage exponent of the next chunk (proposal temperature 1 / a_m)


class ChunkInfo(NamedTuple):
    """Per-chunk diagnostics (stacked over chunks by the scan); never carried."""

    tokens: Array  # int32[N, J], tokens sampled at this chunk by the pre-resampling population
    ancestors: Array  # int32[N], ancestor of each particle after this chunk (identity if none)
    ess: Array  # float[], ESS after this chunk's reweighting, before any resampling
    resampled: Array  # bool[]
    incremental_log_weights: Array  # float[N], a_m log q - log q_beta (+ full term), before A.6 ramp
    log_evidence_increment: Array  # float[]
    exponent: Array  # float[], a_m this chunk was proposed and weighted with


class SMCOutput(NamedTuple):
    """Result of ``power_smc`` (API.md). N particles, P chunks, J token slots."""

    tokens: Array  # int32[N, P, J] full ancestral plan of every terminal particle
    log_weights: Array  # float[N] normalised terminal log weights (logsumexp == 0)
    log_evidence: Array  # float[] log of the SMC estimate of the target's normalising constant Z
    ess: Array  # float[P] ESS after each chunk, before any resampling at that chunk
    resampled: Array  # bool[P]
    ancestors: Array  # int32[P, N]
    degenerate: Array  # bool[] every weight was -inf/NaN (log_weights then uniform)
    final_states: Any  # pytree [N, ...] boundary states s_P of the terminal particles
    incremental_log_weights: Array  # float[P, N] per-chunk increments (pre-resampling population order)
    log_evidence_increments: Array  # float[P]
    exponents: Array  # float[P] stage exponents a_m (proposal temperature 1 / a_m), fixed or chosen adaptively


def _check_inputs(policy: Any, world: Any, config: Any) -> None:
    if not isinstance(config, PowerSMCConfig):
        raise ValueError(f"config must be a psmc.PowerSMCConfig, got {type(config).__name__}")
    check_protocols(policy, world)


def propose_chunk(key: Array, policy: Any, world: Any, states: Any, exponent: Array, top_k: int | None):
    """Extends every particle by one chunk (Algorithm A1, lines 6-8).

    One batched policy forward pass on the N boundary observations, each particle's chunk from
    ``chunk_distribution.propose_tokens`` at inverse temperature a_m (the proposal MH shares), then
    one batched world step. A particle with invalid logits gets weight -inf from its caller (its
    tokens are still in-range bins).

    Returns tokens int32[N, J], log q float[N], log q_beta float[N], valid bool[N], next states, info.
    """
    num = jax.tree_util.tree_leaves(states)[0].shape[0]
    k_tokens, k_world = jax.random.split(key)
    logits = jax.vmap(policy.logits)(jax.vmap(world.observe)(states))
    cd.check_logits_shape(logits[0] if logits.ndim >= 1 else logits)
    tokens, log_q, log_q_beta, valid = jax.vmap(lambda k, z: cd.propose_tokens(k, z, exponent, top_k))(
        jax.random.split(k_tokens, num), logits)  # from a_m * z
    actions = jax.vmap(policy.decode)(tokens)
    next_states, info = jax.vmap(lambda s, a, k: step_world(world, s, a, k))(
        states, actions, jax.random.split(k_world, num))
    return tokens, log_q, log_q_beta, valid, next_states, info


def _finite_or_neg_inf(x: Array) -> Array:
    """Maps NaN and +inf to -inf: such a particle drops out instead of poisoning the population."""
    return jnp.where(jnp.isnan(x) | (x == jnp.inf), -jnp.inf, x)


def backtrack_plans(tokens: Array, ancestors: Array) -> Array:
    """int32[P, N, J], int32[P, N] -> int32[N, P, J]: the ancestral plan of each terminal particle.

    Particle n after chunk m descends from particle ancestors[m, n] of chunk m's population, whose
    chunk-m tokens are tokens[m, ancestors[m, n]]; walking m = P-1, ..., 0 recovers whole plans.
    """
    num = tokens.shape[1]

    def back(lineage, chunk):
        chunk_tokens, chunk_ancestors = chunk
        lineage = chunk_ancestors[lineage]
        return lineage, chunk_tokens[lineage]

    _, plans = jax.lax.scan(back, jnp.arange(num), (tokens, ancestors), reverse=True)
    return jnp.swapaxes(plans, 0, 1)


class Stage(NamedTuple):
    """What ``step`` needs to know about chunk m beyond the carried state (``stage(config, m)``)."""

    config: PowerSMCConfig
    next_exponent: Array  # float[], the fixed ramp's a_{m+1} (a_P = alpha); the adaptive schedule chooses its own
    check: Array  # bool[], the ESS is checked after this chunk (m + 1 = D, 2D, ...)
    last: Array  # bool[], m = P - 1: the final correction to alpha follows


def stage(config: PowerSMCConfig, m: Any) -> Stage:
    """The Stage of chunk m (an int or a traced int32[]) of ``config``."""
    exponents = chunk_exponents(config.alpha, config.horizon, config.ramp_chunks)
    checks = resample_checks(config.horizon, config.resample_every)
    return Stage(config, exponents[m + 1], checks[m], jnp.asarray(m) == config.horizon - 1)


def init(state0: Any, config: PowerSMCConfig) -> SMCState:
    """The population before the first chunk: N copies of ``state0``, equal weights, a_0 (Algorithm A1, line 1).

    a_0 = 1 + (alpha - 1) / R for the fixed ramp (alpha when R = 0), 1 for the adaptive schedule.
    """
    check_state(state0)
    check_traced_scalars(config)
    num = config.num_particles
    exponents = chunk_exponents(config.alpha, config.horizon, config.ramp_chunks)
    return SMCState(
        world_states=broadcast_state(state0, num),
        log_weights=jnp.zeros((num,)),
        log_weights_sum=jnp.log(jnp.float32(num)),
        log_score=jnp.zeros((num,)),
        log_evidence=jnp.zeros(()),
        degenerate=jnp.zeros((), dtype=bool),
        exponent=jnp.ones((), exponents.dtype) if config.schedule == "adaptive" else exponents[0],
    )


def step(key: Array, state: SMCState, policy: Any, world: Any, stage: Stage) -> tuple[SMCState, ChunkInfo]:
    """One chunk of Algorithm A1 (lines 5-16): propose, weight, move to the next stage, maybe resample.

    The increment is a_m log q - log q_{1/a_m} (+ (a_m - 1) log T for target "full", A.2), the stage
    reweighting (a_{m+1} - a_m) * log_score (A.6) with a_{m+1} from the fixed ramp or the adaptive
    schedule (alpha after the last chunk), and systematic resampling at a check when ESS < kappa N.
    """
    check_key(key)
    config = stage.config
    num = state.log_weights.shape[0]
    alpha = jnp.asarray(config.alpha, dtype=jnp.result_type(float))
    a_now = state.exponent
    k_prop, k_res = jax.random.split(key)
    tokens, log_q, log_q_beta, valid, next_states, info = propose_chunk(
        k_prop, policy, world, state.world_states, a_now, config.top_k
    )
    log_t = segment_log_prob(info, config.target, (num,))
    increment = a_now * log_q - log_q_beta + jnp.where(a_now == 1.0, 0.0, (a_now - 1.0) * log_t)
    increment = jnp.where(valid, _finite_or_neg_inf(increment), -jnp.inf)
    log_score = state.log_score + jnp.where(valid, _finite_or_neg_inf(log_q + log_t), -jnp.inf)
    log_w = _finite_or_neg_inf(state.log_weights + increment)
    if config.schedule == "adaptive":  # the next stage's exponent from the particles (psmc.schedule)
        a_next = jnp.where(stage.last, alpha, adaptive_next_exponent(log_w, log_score, a_now, alpha,
                                                                     config.adaptive_ess))
    else:
        a_next = stage.next_exponent
    log_w = _finite_or_neg_inf(log_w + stage_reweighting(a_now, a_next, log_score))

    # Two reductions over the N weights per chunk: lse(w) (evidence, ESS, degeneracy) and lse(2w).
    log_sum = logsumexp(log_w)
    evidence_inc = jnp.where(jnp.isfinite(state.log_weights_sum), log_sum - state.log_weights_sum, -jnp.inf)
    ess_m = ess(log_w, log_sum)
    do_resample = stage.check & (ess_m < config.ess_threshold * num)

    def with_resampling(_):
        idx = RESAMPLERS[config.resampling](k_res, log_w, num)
        return idx, take_particles(next_states, idx), log_score[idx], jnp.zeros_like(log_w), jnp.log(jnp.float32(num))

    def without_resampling(_):
        return jnp.arange(num, dtype=jnp.int32), next_states, log_score, log_w, log_sum

    idx, states, log_score, log_w, log_sum_after = jax.lax.cond(do_resample, with_resampling, without_resampling, None)
    new_state = SMCState(
        world_states=states,
        log_weights=log_w,
        log_weights_sum=log_sum_after,
        log_score=log_score,
        log_evidence=state.log_evidence + evidence_inc,
        degenerate=state.degenerate | (log_sum == -jnp.inf),
        exponent=a_next,
    )
    return new_state, ChunkInfo(tokens, idx, ess_m, do_resample, increment, evidence_inc, a_now)


def run_chunks(key: Array, policy: Any, world: Any, state0: Any, config: PowerSMCConfig) -> tuple[SMCState, ChunkInfo]:
    """``init``, then a ``lax.scan`` of ``step`` over the P chunks (one key of ``split(key, P)`` each):
    the final SMCState and the ChunkInfo stacked over chunks (leading axis P). No genealogy."""
    check_key(key)
    state = init(state0, config)
    horizon = config.horizon
    exponents = chunk_exponents(config.alpha, horizon, config.ramp_chunks)  # once, not per chunk
    stages = (exponents[1:], resample_checks(horizon, config.resample_every), jnp.arange(horizon) == horizon - 1)

    def chunk(carry: SMCState, xs):
        key_m, next_exponent, check, last = xs
        return step(key_m, carry, policy, world, Stage(config, next_exponent, check, last))

    return jax.lax.scan(chunk, state, (jax.random.split(key, horizon), *stages))


def power_smc(key: Array, policy: Any, world: Any, state0: Any, config: PowerSMCConfig) -> SMCOutput:
    """Chunk-level Power-SMC (Algorithm A1) from one boundary state ``state0``: ``run_chunks`` (``init``,
    then a ``lax.scan`` of ``step`` over the P chunks), then the plans recovered from the genealogy.

    Jittable as ``jax.jit(psmc.power_smc)`` (config is a pytree: alpha and ess_threshold traced);
    vmappable over key / state0 / policy / world leaves / alpha.
    """
    _check_inputs(policy, world, config)
    final, infos = run_chunks(key, policy, world, state0, config)  # checks the key
    degenerate = final.degenerate | all_invalid(final.log_weights)
    return SMCOutput(
        tokens=backtrack_plans(infos.tokens, infos.ancestors),
        log_weights=normalize(final.log_weights),
        log_evidence=jnp.where(degenerate, -jnp.inf, final.log_evidence),
        ess=infos.ess,
        resampled=infos.resampled,
        ancestors=infos.ancestors,
        degenerate=degenerate,
        final_states=final.world_states,
        incremental_log_weights=infos.incremental_log_weights,
        log_evidence_increments=infos.log_evidence_increment,
        exponents=infos.exponent,
    )


def select_index(key: Array, out: SMCOutput) -> Array:
    """int32[]: index of one terminal particle drawn from the normalised terminal weights (``out`` of one
    planner; a batch of outputs is refused: jax.vmap the selection)."""
    check_key(key)
    if not (hasattr(out, "tokens") and hasattr(out, "log_weights")):
        raise ValueError(f"out must be a psmc.SMCOutput (tokens, log_weights), got {type(out).__name__}")
    if jnp.ndim(out.log_weights) != 1:  # a batch of outputs would index its batch axis: a plan of the wrong shape
        raise ValueError(f"out.log_weights must be float[N] (one planner's output), got shape "
                         f"{jnp.shape(out.log_weights)}; for a batch of outputs, jax.vmap the selection")
    return jax.random.categorical(key, out.log_weights).astype(jnp.int32)


def select_plan(key: Array, out: SMCOutput) -> Array:
    """int32[P, J]: one plan drawn from the terminal weighted particles (Algorithm A1, line 18)."""
    index = select_index(key, out)  # checks ``out`` first
    return out.tokens[index]
