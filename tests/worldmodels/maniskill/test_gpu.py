"""The physx_cuda path (one env with num_envs=N rows). Runs only where a CUDA GPU and the PhysX GPU
library exist; skipped elsewhere (it has never run on the development machine, which has no GPU)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest


from worldmodels.maniskill.gpu import gpu_physx_available

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not gpu_physx_available(), reason="needs a CUDA GPU and the PhysX GPU library"),
]


def test_gpu_batched_step_is_deterministic_and_matches_shapes():
    from worldmodels.maniskill import make_world

    n = 8
    world = make_world("PickCube-v1", backend="gpu", num_envs=n)
    try:
        s0 = world.reset(jax.random.key(0))
        states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), s0)
        acts = jax.random.uniform(jax.random.key(1), (n, 8, 4), minval=-1, maxval=1)
        keys = jax.random.split(jax.random.key(2), n)
        step = jax.jit(jax.vmap(world.step))
        a, ia = step(states, acts, keys)
        b, ib = step(states, acts, keys)
        assert a.physics.shape == (n, world.layout.physics_dim) and ia["success"].shape == (n, 8)
        # GPU PhysX is not promised bit-exact; a restore must still reproduce closely
        np.testing.assert_allclose(np.asarray(a.physics), np.asarray(b.physics), atol=1e-4)
        # a smaller batch is padded and the padding dropped
        c, _ = jax.vmap(world.step)(jax.tree.map(lambda x: x[:3], states), acts[:3], keys[:3])
        np.testing.assert_allclose(np.asarray(c.physics), np.asarray(a.physics[:3]), atol=1e-4)
    finally:
        world.close()


def test_gpu_pick_cube_planner_runs():
    import psmc
    from policies.maniskill_policy import random_chunk_policy
    from worldmodels.maniskill import make_world

    world = make_world("PickCube-v1", backend="gpu", num_envs=16)
    try:
        policy = random_chunk_policy(world.layout.obs_dim, 0, hidden=32, slot_embed=8, num_bins=16)
        s0 = world.reset(jax.random.key(1))
        out = jax.jit(psmc.power_smc)(jax.random.key(2), policy, world, s0,
                                      psmc.PowerSMCConfig(num_particles=16, horizon=2, ramp_chunks=1))
        assert np.isfinite(float(out.log_evidence))
    finally:
        world.close()
