"""The genealogy, deterministically and without ManiSkill: a tabular world whose state records its
whole path, so each terminal particle's plan ``tokens[i]`` must be the chunk sequence recorded in
``final_states[i]`` (the bit-for-bit replay through a clone is in tests/worldmodels/test_clone.py).

The runs resample at every chunk (kappa = 1, the ramp still running), so every terminal particle's
ancestry crosses several resamplings; the backward pass over ``ancestors`` (docs/method.md "ESS checks and
resampling") must follow each particle's ancestor before reading its tokens.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from tests.helpers.tabular_problems import Problem, random_problem

HORIZON = 6


class PathState(NamedTuple):
    s: jax.Array      # int32[] boundary state (what the policy sees)
    chunks: jax.Array  # int32[P] chunk index taken at each boundary so far (-1: not yet)
    states: jax.Array  # int32[P] the state each chunk led to (the realised noise)
    t: jax.Array      # int32[] chunks taken


class PathWorld(NamedTuple):
    """The tabular world of ``problem``, its state extended by the record of its path."""

    inner: object  # worldmodels.discrete.TabularWorld

    def observe(self, state: PathState):
        return state.s

    def step(self, state: PathState, actions, key):
        nxt, info = self.inner.step(state.s, actions, key)
        c = self.inner.chunk_index(actions)
        return PathState(nxt, state.chunks.at[state.t].set(c), state.states.at[state.t].set(nxt), state.t + 1), info


def sparse_problem():
    """4 states, 4 chunks (J=2, B=2); each (state, chunk) leads to only 2 of the 4 states, so a
    record spliced from two lineages is (very likely) an impossible path."""
    base = random_problem(3, 4, 2, 2)
    rng = np.random.default_rng(0)
    keep = np.zeros_like(base.transition, dtype=bool)
    for s in range(4):
        for c in range(4):
            keep[s, c, rng.choice(4, 2, replace=False)] = True
    t = np.where(keep, base.transition, 0.0)
    return Problem(base.logits, t / t.sum(-1, keepdims=True))


def start_state():
    empty = -jnp.ones(HORIZON, jnp.int32)
    return PathState(jnp.int32(0), empty, empty, jnp.int32(0))


@pytest.mark.parametrize("resample_every,resampling", [(1, "systematic"), (2, "multinomial"), (1, "stratified")])
def test_every_terminal_plan_is_the_path_its_final_state_recorded(resample_every, resampling):
    problem = sparse_problem()
    world = PathWorld(problem.world)
    config = psmc.PowerSMCConfig(num_particles=64, horizon=HORIZON, alpha=3.0, ess_threshold=1.0, ramp_chunks=4,
                                 resample_every=resample_every, resampling=resampling)
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(1), problem.policy, world, start_state(), config)
    flags = np.asarray(out.resampled)
    checks = [(m + 1) % resample_every == 0 for m in range(HORIZON)]
    assert flags.tolist() == checks  # kappa = 1: every check resamples
    # the ancestry really is shuffled: not every particle is its own ancestor at every resampling
    assert np.any(np.asarray(out.ancestors)[flags] != np.arange(64)[None])
    final = jax.tree_util.tree_map(np.asarray, out.final_states)
    chunk_of = jax.vmap(jax.vmap(problem.world.chunk_index))(out.tokens)  # int32[N, P]
    np.testing.assert_array_equal(np.asarray(chunk_of), final.chunks)
    assert np.all(final.t == HORIZON)

    # the recorded outcomes are a real path: every step has positive transition probability
    # (a particle's record is never spliced from two lineages at a wrong boundary)
    log_t = np.asarray(problem.world.log_transition)
    prev = np.concatenate([np.zeros((64, 1), int), final.states[:, :-1]], axis=1)
    assert np.all(np.isfinite(log_t[prev, final.chunks, final.states]))
