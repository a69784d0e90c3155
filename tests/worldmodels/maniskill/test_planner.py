"""Power-SMC through the jitted planner with the real simulator as its world model: the executed
chunks of every terminal particle's ancestral plan reproduce its imagined boundary state."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest


import psmc
from policies.maniskill_policy import random_chunk_policy
from worldmodels.maniskill import make_world

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


@pytest.fixture(scope="module")
def world():
    w = make_world("PickCube-v1", backend="local")
    yield w
    w.close()


def _random_policy(obs_dim):
    """A real (random-weight) binned MLP chunk head: K=8, d_act=4, 16 bins."""
    return random_chunk_policy(obs_dim, 0, hidden=32, slot_embed=8, num_bins=16)


def test_power_smc_plan_replays_to_the_imagined_final_states(world):
    policy = _random_policy(world.layout.obs_dim)
    s0 = world.reset(jax.random.key(11))
    # ess_threshold=1 with checks every chunk forces resampling, so the ancestral paths really branch
    cfg = psmc.PowerSMCConfig(num_particles=4, horizon=3, alpha=2.0, ess_threshold=1.0,
                              ramp_chunks=2, resample_every=1)
    out = jax.jit(psmc.power_smc)(jax.random.key(3), policy, world, s0, cfg)
    assert out.tokens.shape == (4, 3, 32)
    assert bool(jnp.any(out.resampled)) and np.isfinite(float(out.log_evidence))
    for i in range(4):  # execute particle i's plan chunk by chunk from s0
        s = s0
        for m in range(3):
            s, _ = world.step(s, policy.decode(out.tokens[i, m]), jax.random.key(0))
        imagined = jax.tree.map(lambda x: x[i], out.final_states)
        for got, want in zip(jax.tree.leaves(s), jax.tree.leaves(imagined)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    plan = psmc.select_plan(jax.random.key(4), out)
    assert plan.shape == (3, 32)


def test_full_target_with_action_noise_runs(world):
    noisy = world.__class__(world.handle, world.layout, world.chunk_len, jnp.float32(0.05))
    policy = _random_policy(world.layout.obs_dim)
    s0 = world.reset(jax.random.key(12))
    cfg = psmc.PowerSMCConfig(num_particles=3, horizon=2, alpha=2.0, ramp_chunks=0, target="full")
    out = jax.jit(psmc.power_smc)(jax.random.key(5), policy, noisy, s0, cfg)
    assert np.isfinite(float(out.log_evidence)) and np.all(np.isfinite(np.asarray(out.log_weights)))
