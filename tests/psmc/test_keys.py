"""Every psmc entry that takes a PRNG key refuses anything but one key, naming ``key``, before it traces:
an int seed, a batch of keys, raw key data of the wrong shape or dtype. One typed key (jax.random.key)
and one raw key (jax.random.PRNGKey) are both taken, and so is a batch of either under jax.vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from policies.tabular import TabularPolicy
from psmc.sharding import sharded_power_smc
from psmc.smc import init, run_chunks, stage, step
from worldmodels.discrete import TabularWorld

WORLD = TabularWorld.from_probs(np.full((2, 2, 2), 0.5))
POLICY = TabularPolicy(jnp.zeros((2, 1, 2)))
STATE0 = jnp.int32(0)
SMC = psmc.PowerSMCConfig(num_particles=4, horizon=2)
MH = psmc.MHConfig(horizon=2, num_steps=1)
OUT = psmc.power_smc(jax.random.key(0), POLICY, WORLD, STATE0, SMC)

ENTRIES = {
    "power_smc": lambda k: psmc.power_smc(k, POLICY, WORLD, STATE0, SMC),
    "sharded_power_smc": lambda k: sharded_power_smc(k, POLICY, WORLD, STATE0, SMC),
    "run_chunks": lambda k: run_chunks(k, POLICY, WORLD, STATE0, SMC),
    "step": lambda k: step(k, init(STATE0, SMC), POLICY, WORLD, stage(SMC, 0)),
    "mh_plan": lambda k: psmc.mh_plan(k, POLICY, WORLD, STATE0, MH),
    "sample_chunk": lambda k: psmc.sample_chunk(k, POLICY, STATE0, 0.6),
    "select_plan": lambda k: psmc.select_plan(k, OUT),
    "select_index": lambda k: psmc.select_index(k, OUT),
    "systematic_resample": lambda k: psmc.systematic_resample(k, jnp.zeros(4), 4),
    "stratified_resample": lambda k: psmc.stratified_resample(k, jnp.zeros(4), 4),
    "multinomial_resample": lambda k: psmc.multinomial_resample(k, jnp.zeros(4), 4),
}
BAD_KEYS = {
    "an int seed": (0, "got int 0"),
    "two typed keys": (jax.random.split(jax.random.key(0), 2), r"got key<fry>\[2\]"),
    "two raw keys": (jax.random.split(jax.random.PRNGKey(0), 2), r"got uint32\[2, 2\]"),
    "raw data of three words": (jnp.zeros(3, jnp.uint32), r"got uint32\[3\]"),
    "raw data of int32": (jnp.zeros(2, jnp.int32), r"got int32\[2\]"),
}


@pytest.mark.parametrize("entry", ENTRIES)
@pytest.mark.parametrize("bad", BAD_KEYS)
def test_a_wrong_key_is_refused_by_name(entry, bad):
    key, got = BAD_KEYS[bad]
    with pytest.raises(ValueError, match=r"^key must be one PRNG key .*" + got):
        ENTRIES[entry](key)


@pytest.mark.parametrize("entry", ENTRIES)
def test_one_typed_or_raw_key_is_taken_and_a_batch_under_vmap(entry):
    """Traced only (jax.eval_shape): the check reads shapes and dtypes at trace time, and the other tests
    run every entry."""
    call = ENTRIES[entry]
    typed = jax.random.split(jax.random.key(3), 3)
    raw = jax.vmap(jax.random.key_data)(typed)
    for keys in (typed, raw):
        jax.eval_shape(call, keys[0])
        if entry != "sharded_power_smc":  # it places its arguments on devices (device_put): not vmappable
            jax.eval_shape(jax.vmap(call), keys)
