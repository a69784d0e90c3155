"""The tabular world (psmc.exact's oracle world): bad tables and bad token chunks refused by name; the tabular policy
of a numpy table in the un-jitted planners."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld


def test_bad_tables_and_chunks_of_the_wrong_length_are_refused_by_name():
    """from_probs refuses a table that is not [S, C, S] of probability rows; step refuses tokens whose
    B ** J is not the table's C (a wrong J indexed another row, JAX clamping the chunk index)."""
    for probs, match in ((np.full((2, 2), 0.5), "shape"), (np.full((2, 2, 2), 0.7), "probability"),
                         (np.array([[[1.5, -0.5]] * 2] * 2), "probability")):
        with pytest.raises(ValueError, match=f"transition.*{match}"):
            TabularWorld.from_probs(probs)
    with pytest.raises(ValueError, match=r"success_states must be bool\[S\] = bool\[2\].*got shape \(3,\)"):
        TabularWorld.from_probs(np.full((2, 2, 2), 0.5), success_states=np.array([False, True, True]))
    world = TabularWorld.from_probs(np.full((3, 4, 3), 1.0 / 3.0), num_bins=2)  # J = 2 slots of 2 bins
    key = jax.random.PRNGKey(0)
    for bad in (jnp.zeros(1, jnp.int32), jnp.zeros(3, jnp.int32), jnp.zeros((1, 2), jnp.int32)):
        with pytest.raises(ValueError, match="actions must be int32\\[J\\] tokens"):
            world.step(jnp.int32(0), bad, key)
    state, info = jax.jit(world.step)(jnp.int32(0), jnp.array([1, 0], jnp.int32), key)
    np.testing.assert_allclose(info["log_prob"], np.log(1.0 / 3.0), rtol=1e-6)
    assert 0 <= int(state) < 3


def test_a_tabular_policy_of_a_numpy_table_plans_unjitted():
    # numpy's table indexed by a traced state: TracerArrayConversionError inside the un-jitted planners
    world = TabularWorld.from_probs(np.full((3, 2, 3), 1.0 / 3.0), success_states=np.array([False, False, True]))
    policy = TabularPolicy(np.zeros((3, 1, 2), np.float32))
    config = psmc.PowerSMCConfig(num_particles=4, horizon=2)
    out = psmc.power_smc(jax.random.PRNGKey(0), policy, world, jnp.int32(0), config)
    jitted = jax.jit(psmc.power_smc)(jax.random.PRNGKey(0), policy, world, jnp.int32(0), config)
    np.testing.assert_array_equal(out.tokens, jitted.tokens)
    assert psmc.mh_plan(jax.random.PRNGKey(0), policy, world, jnp.int32(0),
                        psmc.MHConfig(horizon=2, block_size=1, num_steps=2)).tokens.shape == (2, 1)
