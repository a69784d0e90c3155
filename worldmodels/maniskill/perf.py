"""Throughput of the ManiSkill bridge: raw simulator stepping, bridge overhead, worker-pool speed-up.

``measure(...)`` returns a JSON-able dict (the perf helper's ``python -m bench perf`` calls it);
``python -m worldmodels.maniskill.perf`` prints it. All numbers are low-level env steps per second
(one env step = ``sim_freq / control_freq`` = 5 PhysX substeps for the tabletop tasks), medians over
interleaved repetitions, compile excluded:

* ``raw_steps_per_s``: ``env.step`` in a loop in this process, no restores (what ManiSkill gives).
* ``raw_restore_steps_per_s``: the same plus the restore of a particle before each chunk of K steps
  (the unavoidable work of an imagined rollout: set physics, controller, elapsed).
* ``bridge_steps_per_s``: ``jax.jit(jax.vmap(world.step))`` over N particles inside ``lax.scan``
  over P chunks with the in-process executor (pure_callback, array conversion, restore, step, read).
* ``bridge_overhead``: ``raw / bridge - 1`` (goal < 0.10); ``bridge_overhead_vs_restore`` the same
  against ``raw_restore`` (the part due to the JAX bridge alone).
* ``pool_steps_per_s`` and ``pool_speedup`` = pool / bridge (one process) with W workers (goal >= 1.7
  on 2 cores). ``load_before``/``load_after`` are the 1-minute load averages: other processes on
  the cores make the speed-up smaller, so quote them with it. ``parallel_ceiling`` is the speed-up
  W processes of a pure-Python busy loop get at that moment (2.0 on 2 idle cores; ~1.0 when other
  sessions keep one core busy) and ``pool_efficiency`` = pool_speedup / parallel_ceiling.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import time

import numpy as np


def _busy(n: int) -> float:
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - t0


def parallel_ceiling(num_workers: int = 2, loops: int = 4_000_000) -> float:
    """Speed-up of ``num_workers`` spawned processes doing a pure-Python busy loop over one process
    doing it alone, right now: what the cores left by other processes allow (2.0 on 2 idle cores)."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(num_workers) as pool:
        pool.map(_busy, [1000] * num_workers)  # start-up
        one = _busy(loops)
        t0 = time.perf_counter()
        pool.map(_busy, [loops] * num_workers)
        many = time.perf_counter() - t0
        one = (one + _busy(loops)) / 2
    return num_workers * one / many


def _timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def measure(num_particles: int = 16, chunks: int = 4, chunk_len: int = 8, repeats: int = 3,
            num_workers: int = 2, env_id: str = "PickCube-v1",
            control_mode: str = "pd_ee_delta_pos") -> dict:
    """Measure raw, bridge and pool throughput (see module doc). Takes about a minute on 2 cores."""
    import jax
    import jax.numpy as jnp

    from worldmodels.maniskill.world import make_world
    from worldmodels.maniskill.env import step_records

    load_before = os.getloadavg()[0]
    local = make_world(env_id, control_mode, backend="local", chunk_len=chunk_len)
    pool = make_world(env_id, control_mode, backend="pool", num_workers=num_workers, chunk_len=chunk_len)
    try:
        n, p, k, a_dim = num_particles, chunks, chunk_len, local.layout.act_dim
        steps = n * p * k
        s0 = local.reset(jax.random.key(0))
        states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), s0)
        acts = jax.random.uniform(jax.random.key(1), (p, n, k, a_dim), minval=-1, maxval=1)
        keys = jax.random.split(jax.random.key(2), n)
        acts_np = np.asarray(acts)
        sim = local.executor.sim
        torch = sim._torch
        flat_actions = torch.from_numpy(np.array(acts_np.reshape(-1, a_dim)))
        rec0 = {f: np.asarray(getattr(states, f)) for f in ("physics", "controller", "elapsed", "task")}

        def raw():
            sim.restore(rec0["physics"][:1], rec0["controller"][:1], rec0["elapsed"][:1], rec0["task"][:1])
            for i in range(steps):
                sim.env.step(flat_actions[i:i + 1])

        def raw_restore():
            rec = rec0
            for m in range(p):
                out = step_records(sim, rec, acts_np[m])
                rec = {f: out[f] for f in rec0}

        def scan_of(world):
            def roll(st, acts):
                def body(s, a):
                    s2, info = jax.vmap(world.step)(s, a, keys)
                    return s2, info["success"]
                return jax.lax.scan(body, st, acts)
            f = jax.jit(roll)
            jax.block_until_ready(f(states, acts))  # compile + warm
            return lambda: jax.block_until_ready(f(states, acts))

        bridge, pooled = scan_of(local), scan_of(pool)
        raw(), raw_restore()  # warm
        times = {"raw": [], "raw_restore": [], "bridge": [], "pool": []}
        for _ in range(repeats):  # interleaved
            for name, fn in (("raw", raw), ("raw_restore", raw_restore), ("bridge", bridge), ("pool", pooled)):
                times[name] += _timed(fn, 1)
        ceiling = parallel_ceiling(num_workers)
        med = {name: statistics.median(ts) for name, ts in times.items()}
        rate = {name: steps / t for name, t in med.items()}
        return {
            "env_id": env_id, "control_mode": control_mode, "num_particles": n, "chunks": p,
            "chunk_len": k, "steps_per_call": steps, "repeats": repeats, "num_workers": num_workers,
            "raw_steps_per_s": rate["raw"], "raw_restore_steps_per_s": rate["raw_restore"],
            "bridge_steps_per_s": rate["bridge"], "pool_steps_per_s": rate["pool"],
            "bridge_overhead": med["bridge"] / med["raw"] - 1.0,
            "bridge_overhead_vs_restore": med["bridge"] / med["raw_restore"] - 1.0,
            "pool_speedup": med["bridge"] / med["pool"],
            "parallel_ceiling": ceiling,
            "pool_efficiency": (med["bridge"] / med["pool"]) / ceiling,
            "times_s": times, "load_before": load_before, "load_after": os.getloadavg()[0],
            "cpu_count": os.cpu_count(), "machine": platform.processor() or platform.machine(),
        }
    finally:
        pool.close()
        local.close()


if __name__ == "__main__":
    import argparse

    from policies.validate import positive_int

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=positive_int(), default=16)
    ap.add_argument("--chunks", type=positive_int(), default=4)
    ap.add_argument("--repeats", type=positive_int(), default=3)
    ap.add_argument("--workers", type=positive_int(), default=2)
    args = ap.parse_args()
    res = measure(args.particles, args.chunks, repeats=args.repeats, num_workers=args.workers)
    res.pop("times_s")
    print(json.dumps(res, indent=1))
