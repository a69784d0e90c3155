"""Configuration validation and the pytree / hashability convention of API.md."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import pytest

import psmc

BAD_SMC = [
    ("num_particles", 0), ("num_particles", 2.5), ("num_particles", True),
    ("horizon", 0), ("horizon", -1),
    ("alpha", 0.0), ("alpha", -1.0), ("alpha", math.inf), ("alpha", math.nan), ("alpha", "big"),
    ("ess_threshold", -0.1), ("ess_threshold", 1.5), ("ess_threshold", math.nan),
    ("resample_every", 0), ("ramp_chunks", -1), ("ramp_chunks", 1.5),
    ("target", "joint"), ("top_k", 0), ("resampling", "residual"),
    ("schedule", "linear"), ("adaptive_ess", 0.0), ("adaptive_ess", 1.0), ("adaptive_ess", math.nan),
]
BAD_MH = [
    ("horizon", 0), ("block_size", 0), ("num_steps", -1), ("num_steps", 3.0),
    ("alpha", 0.0), ("alpha", math.inf), ("temperature", 0.0), ("temperature", -0.6),
    ("temperature", math.nan), ("target", "both"), ("top_k", -2),
]


@pytest.mark.parametrize("field,value", BAD_SMC)
def test_power_smc_config_rejects_bad_field(field, value):
    with pytest.raises(ValueError, match=field):
        psmc.PowerSMCConfig(**{field: value})


@pytest.mark.parametrize("field,value", BAD_MH)
def test_mh_config_rejects_bad_field(field, value):
    with pytest.raises(ValueError, match=field):
        psmc.MHConfig(**{field: value})


def test_defaults_are_table_a1():
    c = psmc.PowerSMCConfig()
    assert (c.num_particles, c.horizon, c.alpha, c.ess_threshold, c.ramp_chunks, c.resample_every) == (
        64, 10, 2.5, 0.5, 7, 2)
    m = psmc.MHConfig()
    assert (m.horizon, m.block_size, m.num_steps, m.alpha, m.temperature) == (10, 10, 64, 2.5, 0.6)


def test_with_horizon_scales_the_ramp_and_keeps_a_whole_plan_block():
    # Table A1's ramp ends after 7 of 10 chunks: over P chunks after ceil(0.7 P), never after more than 7
    ramps = {p: psmc.PowerSMCConfig().with_horizon(p).ramp_chunks for p in (1, 2, 3, 5, 10, 12)}
    assert ramps == {1: 1, 2: 2, 3: 3, 5: 4, 10: 7, 12: 7}
    short = psmc.PowerSMCConfig(num_particles=8, alpha=4.0, ramp_chunks=2).with_horizon(3)
    assert (short.num_particles, short.horizon, short.alpha, short.ramp_chunks) == (8, 3, 4.0, 1)  # ceil(2 * 3 / 10)
    assert psmc.PowerSMCConfig(ramp_chunks=0).with_horizon(4).ramp_chunks == 0  # no ramp stays no ramp
    # mh: the block stays the whole plan (B = P), or is cut to the plan
    assert (psmc.MHConfig().with_horizon(3).block_size, psmc.MHConfig().with_horizon(12).block_size) == (3, 12)
    assert psmc.MHConfig(block_size=4).with_horizon(3).block_size == 3
    assert psmc.MHConfig(block_size=4).with_horizon(12).block_size == 4
    with pytest.raises(ValueError, match="horizon"):
        psmc.PowerSMCConfig().with_horizon(0)


def test_config_is_a_pytree_with_traced_alpha_and_static_shapes():
    c = psmc.PowerSMCConfig(alpha=3.0, ess_threshold=0.4)
    leaves, treedef = jax.tree_util.tree_flatten(c)
    assert leaves == [3.0, 0.4, 0.5]  # alpha, ess_threshold, adaptive_ess
    # Unflattening with tracers (under jit / vmap) must not trip validation.
    out = jax.jit(lambda cfg: cfg.alpha * 2 + cfg.ess_threshold)(c)
    assert float(out) == pytest.approx(6.4)
    alphas = jax.vmap(lambda a: dataclasses.replace(c, alpha=a).alpha)(jnp.array([1.5, 2.5]))
    assert alphas.shape == (2,)
    # Replacing a static field changes the treedef (a recompile), replacing alpha does not.
    assert jax.tree_util.tree_structure(dataclasses.replace(c, alpha=9.0)) == treedef
    assert jax.tree_util.tree_structure(dataclasses.replace(c, horizon=3)) != treedef


def test_config_from_python_numbers_is_hashable():
    a, b = psmc.PowerSMCConfig(alpha=2.0), psmc.PowerSMCConfig(alpha=2.0)
    assert hash(a) == hash(b) and a == b
    assert hash(psmc.MHConfig()) == hash(psmc.MHConfig())


def test_power_smc_and_mh_reject_wrong_config_type_bad_protocol_objects_and_a_leafless_state():
    from policies.tabular import TabularPolicy
    from worldmodels.discrete import TabularWorld
    import numpy as np

    world = TabularWorld.from_probs(np.full((2, 2, 2), 0.5))
    policy = TabularPolicy(jnp.zeros((2, 1, 2)))
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="config"):
        psmc.power_smc(key, policy, world, jnp.int32(0), psmc.MHConfig())
    with pytest.raises(ValueError, match="policy"):
        psmc.power_smc(key, object(), world, jnp.int32(0), psmc.PowerSMCConfig(num_particles=4, horizon=2))
    with pytest.raises(ValueError, match="world"):
        psmc.power_smc(key, policy, object(), jnp.int32(0), psmc.PowerSMCConfig(num_particles=4, horizon=2))
    with pytest.raises(ValueError, match="config"):
        psmc.mh_plan(key, policy, world, jnp.int32(0), psmc.PowerSMCConfig())
    mh = psmc.MHConfig(horizon=2, num_steps=1)
    with pytest.raises(ValueError, match="policy must implement"):
        psmc.mh_plan(key, object(), world, jnp.int32(0), mh)
    with pytest.raises(ValueError, match="world must implement"):
        psmc.mh_plan(key, policy, object(), jnp.int32(0), mh)
    for state0 in (None, ()):  # no leaf to batch particles along (was an IndexError deep in the first chunk)
        with pytest.raises(ValueError, match="state0 must be a pytree with at least one array leaf"):
            psmc.power_smc(key, policy, world, state0, psmc.PowerSMCConfig(num_particles=4, horizon=2))
        with pytest.raises(ValueError, match="state0"):
            psmc.mh_plan(key, policy, world, state0, mh)
        with pytest.raises(ValueError, match="state0"):
            psmc.smc.init(state0, psmc.PowerSMCConfig(num_particles=4, horizon=2))


def test_a_traced_field_that_is_not_a_scalar_is_refused_by_name_and_a_vmapped_config_runs():
    """A config may hold arrays (a vmapped axis of configs), but where a planner runs each traced field
    is one number: an array there was a broadcasting error deep in the first chunk (alpha), a shape error
    in lax.cond (ess_threshold), or, for MH's temperature of shape (1,), no error at all."""
    from policies.tabular import TabularPolicy
    from worldmodels.discrete import TabularWorld
    import numpy as np

    world = TabularWorld.from_probs(np.full((2, 2, 2), 0.5))
    policy = TabularPolicy(jnp.zeros((2, 1, 2)))
    key, state0, two = jax.random.PRNGKey(0), jnp.int32(0), jnp.array([0.5, 0.6])
    smc = psmc.PowerSMCConfig(num_particles=4, horizon=2, ramp_chunks=2)
    mh = psmc.MHConfig(horizon=2, num_steps=1)
    for field in ("alpha", "ess_threshold", "adaptive_ess"):
        bad = dataclasses.replace(smc, **{field: two + 1.0 if field == "alpha" else two})
        for run in (psmc.power_smc, jax.jit(psmc.power_smc)):
            with pytest.raises(ValueError, match=f"config.{field} must be a scalar where the planner runs, got shape"):
                run(key, policy, world, state0, bad)
        with pytest.raises(ValueError, match=f"config.{field} must be a scalar"):
            psmc.smc.init(state0, bad)
    for field in ("alpha", "temperature"):
        with pytest.raises(ValueError, match=rf"config.{field} must be a scalar .* shape \(1,\)"):
            psmc.mh_plan(key, policy, world, state0, dataclasses.replace(mh, **{field: jnp.array([2.0])}))
    with pytest.raises(ValueError, match="temperature must be a scalar"):
        psmc.sample_chunk(key, policy, state0, two)
    # the supported ways: a config whose traced fields share a leading axis, and a function of one value
    batched = dataclasses.replace(smc, alpha=two + 1.0, ess_threshold=two, adaptive_ess=two)
    out = jax.vmap(lambda c: psmc.power_smc(key, policy, world, state0, c))(batched)
    one = psmc.power_smc(key, policy, world, state0, dataclasses.replace(smc, alpha=1.6, ess_threshold=0.6,
                                                                         adaptive_ess=0.6))
    np.testing.assert_array_equal(np.asarray(out.tokens[1]), np.asarray(one.tokens))
    tokens = jax.vmap(lambda t: psmc.sample_chunk(key, policy, state0, t))(two)
    assert tokens.shape == (2, 1)  # two temperatures, J = 1 slot
