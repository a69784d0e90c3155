"""Throughput of the Meta-World bridge against raw MuJoCo, in one run (``python -m bench perf``'s
``metaworld`` section; ``python -m worldmodels.metaworld.perf`` prints it). Low-level env steps per
second (one Meta-World step = 5 ``mj_step`` frames of 2.5 ms), medians over repetitions, compile
excluded:

* ``raw_mj_step_per_s``: ``mujoco.mj_step`` frames alone (no Meta-World, no restore);
  ``raw_env_steps_per_s`` = that / 5, the ceiling for env steps;
* ``gym_steps_per_s``: Meta-World's ``env.step`` in a loop, full ``evaluate_state`` (reward + success);
* ``bridge_local_steps_per_s``: ``jit(vmap(world.step))`` over N particles x 8 steps, one process,
  the success-only path (restore, step, read, pure_callback);
* ``bridge_pool_steps_per_s``: the same on the 2-worker pool;
* ``psmc_plan_s``: one ``jit(psmc.power_smc)`` plan, N=64 particles x P=10 chunks of 8 steps (5120
  env steps) on the pool, the multi-task head with random weights (the cost does not depend on them).
"""
from __future__ import annotations

import json
import os
import statistics
import time

import numpy as np


def _median(fn, reps: int) -> float:
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def measure(task: str = "pick-place-v3", num_particles: int = 64, horizon: int = 10, reps: int = 3,
            workers: int = 2) -> dict:
    import jax
    import jax.numpy as jnp
    import mujoco

    import psmc
    from policies.metaworld_policy import random_chunk_policy
    from worldmodels.clone import ClonableWorld
    from worldmodels.metaworld import make_world
    from worldmodels.metaworld.sim import MetaWorldSim

    out = {"task": task, "num_particles": num_particles, "horizon": horizon, "workers": workers,
           "load_before": os.getloadavg()[0]}
    sim = MetaWorldSim(task)
    sim.reset(0, "training")
    m, d = sim.env.model, sim.env.data
    frames = 2000
    out["raw_mj_step_per_s"] = frames / _median(lambda: [mujoco.mj_step(m, d) for _ in range(frames)], reps)
    out["raw_env_steps_per_s"] = out["raw_mj_step_per_s"] / sim.env.frame_skip
    sim.reset(0, "training")
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (400, 4)).astype(np.float32)
    out["gym_steps_per_s"] = 400 / _median(lambda: [sim.env.step(a) for a in acts], reps)
    sim.close()
    N, K = num_particles, 8
    policy = random_chunk_policy(1, 0)
    for backend in ("local", "pool"):
        world = make_world(task, backend=backend, num_workers=workers if backend == "pool" else None)
        try:
            s0 = world.reset(jax.random.key(0))
            batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (N,) + x.shape), s0)
            a = jax.random.uniform(jax.random.key(1), (N, K, 4), minval=-1, maxval=1)
            keys = jax.random.split(jax.random.key(2), N)
            step = jax.jit(jax.vmap(world.step))
            jax.block_until_ready(step(batch, a, keys))
            out[f"bridge_{backend}_steps_per_s"] = N * K / _median(lambda: jax.block_until_ready(step(batch, a, keys)), reps)
            if backend == "pool":
                w = ClonableWorld(world.with_setting("training", instruction=(1.0,)))
                cfg = psmc.PowerSMCConfig(num_particles=N, horizon=horizon)
                plan = jax.jit(lambda k, s: psmc.power_smc(k, policy, w, s, cfg).tokens)
                st = w.reset(jax.random.key(3))
                jax.block_until_ready(plan(jax.random.key(4), st))
                out["psmc_plan_s"] = _median(lambda: jax.block_until_ready(plan(jax.random.key(5), st)), reps)
                out["psmc_env_steps"] = N * horizon * K
        finally:
            world.close()
    out["bridge_pool_over_raw_env"] = out["bridge_pool_steps_per_s"] / out["raw_env_steps_per_s"]
    out["load_after"] = os.getloadavg()[0]
    return out


if __name__ == "__main__":
    import argparse

    from policies.validate import positive_int

    ap = argparse.ArgumentParser(prog="python -m worldmodels.metaworld.perf", description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pick-place-v3")
    ap.add_argument("--particles", type=positive_int(), default=64)
    ap.add_argument("--horizon", type=positive_int(), default=10)
    ap.add_argument("--reps", type=positive_int(), default=3)
    ap.add_argument("--workers", type=positive_int(), default=2)
    args = ap.parse_args()
    print(json.dumps(measure(args.task, args.particles, args.horizon, args.reps, args.workers), indent=1))
