"""Bad policies and invalid logits: clear trace-time errors, NaN-free drop-out, degenerate flag."""
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from psmc import exact
from tests.helpers.tabular_problems import histogram_tolerance
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld


class FlatLogitsPolicy(NamedTuple):
    """Returns float[B] instead of float[J, B]."""

    table: jax.Array

    def logits(self, obs):
        return self.table[obs, 0]

    def decode(self, tokens):
        return tokens


def _transition():
    # 3 states, 1 slot x 2 bins; chunk 0 from state 0 leads to state 1, chunk 1 to state 2 (absorbing).
    t = np.zeros((3, 2, 3))
    t[0, 0, 1] = t[0, 1, 2] = 1.0
    t[1, :, 1] = t[2, :, 2] = 1.0
    return t


def _world():
    return TabularWorld.from_probs(_transition(), num_bins=2)


CFG = psmc.PowerSMCConfig(num_particles=32, horizon=3, alpha=2.0, ramp_chunks=2, resample_every=1)


def test_wrong_logits_shape_is_refused_at_trace_time():
    policy = FlatLogitsPolicy(jnp.zeros((3, 1, 2)))
    with pytest.raises(ValueError, match=r"float\[J, B\]"):
        jax.jit(psmc.power_smc)(jax.random.PRNGKey(0), policy, _world(), jnp.int32(0), CFG)
    with pytest.raises(ValueError, match=r"float\[J, B\]"):
        psmc.mh_plan(jax.random.PRNGKey(0), policy, _world(), jnp.int32(0), psmc.MHConfig(horizon=2, block_size=2, num_steps=2))
    with pytest.raises(ValueError, match=r"float\[J, B\]"):
        psmc.sample_chunk(jax.random.PRNGKey(0), policy, jnp.int32(0), 0.6)


def _bad_step_world(how: str):
    """The tabular world whose step breaks the protocol's (next_state, info) pair in the way ``how`` names."""

    class BadStepWorld(NamedTuple):
        world: TabularWorld

        def observe(self, state):
            return self.world.observe(state)

        def step(self, state, actions, key):
            next_state, info = self.world.step(state, actions, key)
            return {"state_only": next_state, "triple": (next_state, info, info), "info_list": (next_state, []),
                    "no_log_prob": (next_state, {}), "shape": (next_state[None], info),
                    "dtype": (next_state.astype(jnp.float32), info), "structure": ((next_state,), info)}[how]

    return BadStepWorld(_world())


@pytest.mark.parametrize("how, got", [
    ("state_only", r"\(state, actions, key\) must return \(next_state, info\) .*an array of shape \(\)"),
    ("triple", r"\(state, actions, key\) must return \(next_state, info\) .*a tuple of 3"),
    ("info_list", r"\(state, actions, key\) must return \(next_state, info\) .*a dict, got"),
    # a next state unlike the state: power_smc's scan raised a TypeError, mh_plan broadcast it silently
    ("shape", r" must return a next state of the input state's shapes and dtypes: state is int32\[\], "
              r"the next state's int32\[1\]"),
    ("dtype", r" must return a next state .*state is int32\[\], the next state's float32\[\]"),
    ("structure", r" must return a next state of the input state's pytree structure"),
])
def test_a_world_step_that_breaks_the_protocol_is_refused_by_name_at_trace_time(how, got):
    world, policy = _bad_step_world(how), TabularPolicy(jnp.zeros((3, 1, 2)))
    message = "world.step" + got
    with pytest.raises(ValueError, match=message):
        jax.jit(psmc.power_smc)(jax.random.PRNGKey(0), policy, world, jnp.int32(0), CFG)
    with pytest.raises(ValueError, match=message):
        psmc.mh_plan(jax.random.PRNGKey(0), policy, world, jnp.int32(0),
                     psmc.MHConfig(horizon=2, block_size=2, num_steps=2))


def test_the_full_target_without_info_log_prob_is_refused_by_name_and_the_policy_target_ignores_it():
    world, policy = _bad_step_world("no_log_prob"), TabularPolicy(jnp.zeros((3, 1, 2)))
    mh_config = psmc.MHConfig(horizon=2, block_size=2, num_steps=2)
    with pytest.raises(ValueError, match=r'target="full" needs the world to return info\["log_prob"\]'):
        psmc.power_smc(jax.random.PRNGKey(0), policy, world, jnp.int32(0), dataclasses.replace(CFG, target="full"))
    with pytest.raises(ValueError, match=r'target="full" needs the world to return info\["log_prob"\]'):
        psmc.mh_plan(jax.random.PRNGKey(0), policy, world, jnp.int32(0), dataclasses.replace(mh_config, target="full"))
    assert not psmc.power_smc(jax.random.PRNGKey(0), policy, world, jnp.int32(0), CFG).degenerate
    assert psmc.mh_plan(jax.random.PRNGKey(0), policy, world, jnp.int32(0), mh_config).tokens.shape == (2, 1)


@pytest.mark.parametrize("bad", [jnp.nan, jnp.inf, "empty"])
def test_invalid_logits_in_some_states_drop_those_particles(bad):
    table = np.zeros((3, 1, 2), np.float32)
    if bad == "empty":
        table[1, 0, :] = -np.inf  # a slot with no admissible bin
    else:
        table[1, 0, 0] = bad  # state 1 (reached by chunk 0) has invalid logits
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(1), TabularPolicy(jnp.asarray(table)), _world(), jnp.int32(0), CFG)
    leaves = [out.log_weights, out.ess, out.log_evidence, out.incremental_log_weights]
    assert not any(bool(jnp.any(jnp.isnan(x))) for x in leaves)
    assert not bool(out.degenerate)
    weights = np.exp(np.asarray(out.log_weights))
    first_chunk = np.asarray(out.tokens[:, 0, 0])
    # Every particle that went to state 1 has weight exactly 0; the others carry all the mass.
    assert np.all(weights[first_chunk == 0] == 0.0)
    np.testing.assert_allclose(weights[first_chunk == 1].sum(), 1.0, rtol=1e-5)
    assert np.isfinite(float(out.log_evidence))
    assert int(out.tokens.min()) >= 0 and int(out.tokens.max()) < 2


def test_all_nan_logits_are_degenerate_with_uniform_weights_and_valid_tokens():
    policy = TabularPolicy(jnp.full((3, 1, 2), jnp.nan))
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(2), policy, _world(), jnp.int32(0), CFG)
    assert bool(out.degenerate)
    np.testing.assert_allclose(np.asarray(out.log_weights), -np.log(CFG.num_particles), rtol=1e-6)
    assert float(out.log_evidence) == -np.inf
    assert int(out.tokens.min()) >= 0 and int(out.tokens.max()) < 2
    assert not bool(jnp.any(jnp.isnan(out.ess)))
    plan = psmc.select_plan(jax.random.PRNGKey(3), out)
    assert plan.shape == (3, 1) and int(plan.min()) >= 0 and int(plan.max()) < 2
    mh = psmc.mh_plan(jax.random.PRNGKey(4), policy, _world(), jnp.int32(0), psmc.MHConfig(horizon=3, block_size=3, num_steps=5))
    assert int(mh.tokens.min()) >= 0 and int(mh.tokens.max()) < 2
    chunk = psmc.sample_chunk(jax.random.PRNGKey(5), policy, jnp.int32(0), 0.6)
    assert int(chunk.min()) >= 0 and int(chunk.max()) < 2


def test_masked_bins_are_never_sampled():
    table = np.zeros((3, 1, 2), np.float32)
    table[:, 0, 1] = -np.inf  # bin 1 may never be chosen
    policy = TabularPolicy(jnp.asarray(table))
    out = psmc.power_smc(jax.random.PRNGKey(6), policy, _world(), jnp.int32(0), CFG)
    assert int(out.tokens.max()) == 0 and not bool(out.degenerate)
    keys = jax.random.split(jax.random.PRNGKey(7), 200)
    chunks = jax.vmap(lambda k: psmc.sample_chunk(k, policy, jnp.int32(0), 0.25))(keys)
    assert int(chunks.max()) == 0


class BadLogProbWorld(NamedTuple):
    """``_world()`` whose info["log_prob"] is ``bad`` (NaN or +inf) on the transition into state 1."""

    inner: TabularWorld
    bad: float

    def observe(self, state):
        return state

    def step(self, state, actions, key):
        nxt, info = self.inner.step(state, actions, key)
        return nxt, {**info, "log_prob": jnp.where(nxt == 1, self.bad, info["log_prob"])}


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_invalid_rollout_log_prob_drops_the_particle_with_the_full_target(bad):
    # kappa = 0 (no resampling) and no ramp: the particles are iid proposal draws, the proposal at
    # T = 1/alpha makes every valid particle's weight the same constant (deterministic world), so
    # the weighted plans are the valid draws, an exact sample of the target given chunk 0 = 1.
    table = np.asarray(np.random.default_rng(0).normal(size=(3, 1, 2)), np.float32)
    policy = TabularPolicy(jnp.asarray(table))
    config = psmc.PowerSMCConfig(num_particles=256, horizon=3, alpha=2.0, ess_threshold=0.0, ramp_chunks=0,
                                 target="full")
    keys = jax.random.split(jax.random.PRNGKey(8), 64)
    out = jax.jit(jax.vmap(lambda k: psmc.power_smc(k, policy, BadLogProbWorld(_world(), bad), jnp.int32(0), config)))(
        keys)
    for leaf in (out.log_weights, out.ess, out.log_evidence, out.incremental_log_weights):
        assert not bool(jnp.any(jnp.isnan(leaf)))
    assert not bool(jnp.any(out.degenerate)) and np.all(np.isfinite(np.asarray(out.log_evidence)))
    weights = np.exp(np.asarray(out.log_weights, np.float64))
    first = np.asarray(out.tokens[:, :, 0, 0])
    assert np.all(weights[first == 0] == 0.0)
    np.testing.assert_allclose((weights * (first == 1)).sum(1), 1.0, rtol=1e-5)
    valid = first == 1
    np.testing.assert_allclose(weights[valid], np.broadcast_to(1 / valid.sum(1, keepdims=True), valid.shape)[valid],
                               rtol=1e-4)
    # the law of the valid plans: the target given chunk 0 = 1, i.e. chunks 1 and 2 from state 2
    log_p, _ = exact.power_target(table, np.asarray(_transition()), 0, 3, 2.0, "full")
    given = np.where(np.arange(8) >= 4, np.exp(log_p), 0.0)
    given /= given.sum()
    plans = exact.plan_index(np.asarray(out.tokens)[valid], 2)
    freq = np.bincount(plans, minlength=8) / plans.size
    assert exact.total_variation(np.log(np.maximum(given, 1e-300)), freq) < histogram_tolerance(
        np.log(np.maximum(given, 1e-300)), plans.size)


def test_mh_leaves_invalid_logits_and_targets_the_valid_plans():
    # State 1 (reached by chunk 0) has NaN logits: any plan through it has target mass 0. A move at
    # r = 0 proposing chunk 1 (probability 1/3 * 1/2 per move) is always accepted (its Delta is
    # +inf), so after 100 moves a chain is still in the invalid branch with probability
    # <= (5/6)^100 ~ 1e-8; the valid plans continue from state 2, whose logits are all 0: uniform.
    table = np.zeros((3, 1, 2), np.float32)
    table[1, 0, 0] = np.nan
    policy = TabularPolicy(jnp.asarray(table))
    config = psmc.MHConfig(horizon=3, block_size=3, num_steps=100, alpha=2.5, temperature=1.0)
    chains = 4000
    keys = jax.random.split(jax.random.PRNGKey(9), chains)
    out = jax.jit(jax.vmap(lambda k: psmc.mh_plan(k, policy, _world(), jnp.int32(0), config)))(keys)
    tokens = np.asarray(out.tokens[:, :, 0])
    assert np.all(tokens[:, 0] == 1), "a chain stayed on a plan through the invalid state"
    assert np.all(np.isfinite(np.asarray(out.log_q))) and np.all(np.asarray(out.final_state) == 2)
    freq = np.bincount(tokens[:, 1] * 2 + tokens[:, 2], minlength=4) / chains
    uniform = np.log(np.full(4, 0.25))
    assert exact.total_variation(uniform, freq) < histogram_tolerance(uniform, chains)
