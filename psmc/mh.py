"""Suffix-regeneration Metropolis-Hastings planning, Algorithm A2 of paper.md (Appendices B, D).

The plan of P chunks is grown block by block (block size B). After each block, M moves pick an
edit chunk r uniformly among the current L chunks, regenerate the suffix r..L-1 from the stored
boundary state s_r with the tempered proposal q_{theta, beta}, and accept with probability
min(1, exp(Delta)), where (Appendix B)

    Delta        = alpha * sum_{j=r}^{L-1} [log q(A'_j) - log q(A_j)]
                 + sum_{j=r}^{L-1} [log q_beta(A_j) - log q_beta(A'_j)]              (policy-only)
    Delta_full   = Delta + (alpha - 1) * sum_{j=r}^{L-1} [log T(xi'_j) - log T(xi_j)]     (full).

Serial by nature; ``jax.vmap`` runs independent chains. Every regeneration runs exactly the
chunks it regenerates (a ``fori_loop`` with a traced start), so a move costs L - r world steps.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

import psmc.chunk_distribution as cd
from psmc.config import MHConfig, check_traced_scalars
from psmc.keys import check_key
from psmc.protocols import check_protocols, check_state, segment_log_prob, step_world
from psmc._tree import broadcast_state, get_at, set_at, where

Array = jax.Array


class MHState(NamedTuple):
    """The current imagined plan and everything its acceptance ratios need (P chunks)."""

    tokens: Array  # int32[P, J]
    log_q: Array  # float[P] base log q(A_j | x_j) (-inf where the policy's logits were invalid)
    log_q_beta: Array  # float[P] proposal log q_beta(A_j | x_j)
    log_t: Array  # float[P] log T_j(xi_j) (zeros for target "policy")
    boundary_states: Any  # pytree [P + 1, ...] boundary states s_0 .. s_P


class MHOutput(NamedTuple):
    """Result of ``mh_plan`` (API.md)."""

    tokens: Array  # int32[P, J] the final plan
    acceptance_rate: Array  # float[] accepted / proposed moves (0 when num_steps == 0)
    log_q: Array  # float[P] base log-probabilities of the final plan's chunks
    final_state: Any  # boundary state s_P at the end of the final plan


def _one_chunk(key, policy, world, state, inverse_temperature, top_k, target):
    """Samples A_j ~ q_beta(. | x_j) and rolls one chunk. Returns tokens, log q, log q_beta, log T, next state."""
    k_tok, k_world = jax.random.split(key)
    logits = policy.logits(world.observe(state))
    cd.check_logits_shape(logits)
    tokens, log_q, log_q_beta, _ = cd.propose_tokens(k_tok, logits, inverse_temperature, top_k)
    next_state, info = step_world(world, state, policy.decode(tokens), k_world)
    return tokens, log_q, log_q_beta, segment_log_prob(info, target, ()), next_state


def regenerate(key, policy, world, plan: MHState, start, stop, config: MHConfig) -> MHState:
    """Redraws chunks start..stop-1 of ``plan`` from boundary state s_start (Algorithm A2, 5-8 / 13-16)."""
    inverse_temperature = 1.0 / config.temperature

    def body(j, current: MHState):
        tokens, log_q, log_q_beta, log_t, nxt = _one_chunk(
            jax.random.fold_in(key, j), policy, world, get_at(current.boundary_states, j),
            inverse_temperature, config.top_k, config.target,
        )
        return MHState(
            tokens=current.tokens.at[j].set(tokens),
            log_q=current.log_q.at[j].set(log_q),
            log_q_beta=current.log_q_beta.at[j].set(log_q_beta),
            log_t=current.log_t.at[j].set(log_t),
            boundary_states=set_at(current.boundary_states, j + 1, nxt),
        )

    return jax.lax.fori_loop(start, stop, body, plan)


def log_acceptance_ratio(current: MHState, proposed: MHState, start, stop, config: MHConfig) -> Array:
    """float[]: Delta (or Delta_full) of Appendix B over the regenerated chunks start..stop-1."""
    j = jnp.arange(current.log_q.shape[0])
    in_suffix = (j >= start) & (j < stop)

    def suffix_sum(x):
        return jnp.sum(jnp.where(in_suffix, x, 0.0))

    def diff(new, old):
        # -inf - (-inf) is an invalid chunk on both sides: no information, contributes 0.
        return jnp.where((new == old), 0.0, new - old)

    delta = config.alpha * suffix_sum(diff(proposed.log_q, current.log_q))
    delta = delta + suffix_sum(diff(current.log_q_beta, proposed.log_q_beta))
    if config.target == "full":
        delta = delta + (config.alpha - 1.0) * suffix_sum(diff(proposed.log_t, current.log_t))
    return jnp.where(jnp.isnan(delta), -jnp.inf, delta)


def mh_plan(key: Array, policy: Any, world: Any, state0: Any, config: MHConfig) -> MHOutput:
    """Suffix-regeneration MH planning (Algorithm A2) from boundary state ``state0``.

    Jittable (config is a pytree with alpha and temperature traced) and vmappable over chains.
    """
    if not isinstance(config, MHConfig):
        raise ValueError(f"config must be a psmc.MHConfig, got {type(config).__name__}")
    check_key(key)
    check_protocols(policy, world)
    check_state(state0)
    check_traced_scalars(config)
    horizon, block, moves = config.horizon, config.block_size, config.num_steps
    num_blocks = -(-horizon // block)

    # Probe one chunk for shapes (tokens int32[J]) without running anything.
    probe = jax.eval_shape(
        lambda k: _one_chunk(k, policy, world, state0, 1.0, config.top_k, config.target), key
    )
    plan = MHState(
        tokens=jnp.zeros((horizon,) + probe[0].shape, jnp.int32),
        log_q=jnp.zeros((horizon,)),
        log_q_beta=jnp.zeros((horizon,)),
        log_t=jnp.zeros((horizon,)),
        boundary_states=broadcast_state(state0, horizon + 1),
    )
    block_keys = jax.random.split(key, num_blocks)

    def grow_block(m, carry):
        """Block m: extend the plan to L = min((m + 1) B, P) chunks, then M moves (Algorithm A2, 4-17)."""
        plan, n_accepted = carry
        length = jnp.minimum((m + 1) * block, horizon)
        k_extend, k_moves = jax.random.split(block_keys[m])
        plan = regenerate(k_extend, policy, world, plan, m * block, length, config)

        def move(i, carry):
            current, n_acc = carry
            k_r, k_regen, k_u = jax.random.split(jax.random.fold_in(k_moves, i), 3)
            r = jax.random.randint(k_r, (), 0, length)
            proposed = regenerate(k_regen, policy, world, current, r, length, config)
            delta = log_acceptance_ratio(current, proposed, r, length, config)
            accept = jnp.log(jax.random.uniform(k_u, ())) < delta
            nxt = where(accept, proposed, current)
            return nxt, n_acc + accept

        return jax.lax.fori_loop(0, moves, move, (plan, n_accepted))

    # one traced block body, not one copy per block: compile time does not grow with the number of blocks
    plan, accepted = jax.lax.fori_loop(0, num_blocks, grow_block, (plan, jnp.zeros(())))
    total = num_blocks * moves
    return MHOutput(
        tokens=plan.tokens,
        acceptance_rate=accepted / max(total, 1),
        log_q=plan.log_q,
        final_state=get_at(plan.boundary_states, horizon),
    )
