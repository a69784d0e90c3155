"""How reproducible ManiSkill CPU rollouts are through the bridge: ``python tools/maniskill_determinism.py``.

A restored state (physics + controller + elapsed steps + task) does not fully determine the outcome
of a step on the CPU backend: at finger-cube contact (the grasp) the result also depends on what the
env simulated before the restore (found 2026-12-15; docs/maniskill.md, "Determinism"). Away from
contact, steps are bit-exact functions of the restored state (tests/worldmodels/maniskill/test_bridge.py).

Consequences: a rollout is reproducible when every row is simulated by the same env after the same
rows, i.e. the same calls in the same order on a schedule that assigns rows to workers by position
(``WorkerPool(slices_per_worker=1)``, or the local backend). The pool's default dynamic schedule
(idle workers take the next slice) makes contact steps differ from run to run, and so does a batch
of another composition. The base policy's data are collected on the fixed schedule
(``policies.maniskill_policy.load_or_train``).

This module runs closed-loop expert episodes (DART kicks, as in the demonstrations) in several
configurations and prints, per episode, the first low-level step at which the observations differ
from the reference run (-1: identical). With ``--replay POLICY`` (a cached policy stem, e.g.
``.cache/policies/maniskill_pickcube_<digest>``) it also plans with Power-SMC in the clone (N=16,
P=10, Table A1 otherwise) on training episodes, executes the selected particle's plan in the same
simulator and reports whether it ends where imagination ended, and how far apart the cubes are.
"""
from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from policies.maniskill_expert import PickCubeExpertConfig, collect_demonstrations
from policies.validate import positive_int


def first_difference(a: np.ndarray, b: np.ndarray) -> list[int]:
    """Per episode the first step t with obs a[e, t] != b[e, t] (obs float[E, T, D]); -1 if none."""
    diff = np.any(a != b, axis=-1)
    return [int(np.argmax(d)) if d.any() else -1 for d in diff]


def expert_rollouts(world1, key, episodes: int, steps: int, batch: int) -> np.ndarray:
    """obs float32[E, T, D] of kicked expert episodes (the demonstrations' noise) on ``world1``."""
    return collect_demonstrations(world1, key, episodes, steps, PickCubeExpertConfig(noise=0.4, noise_every=16), batch)[0]


def measure(episodes: int = 8, steps: int = 40, workers: int = 2, seed: int = 7) -> dict:
    """First differing step per episode for each configuration against its reference run."""
    from worldmodels.maniskill.settings import SettingWorld, make_base_world

    key = jax.random.PRNGKey(seed)
    out = {}
    for name, kwargs in (("local", dict(backend="local")),
                         ("pool_fixed", dict(backend="pool", num_workers=workers, slices_per_worker=1)),
                         ("pool_dynamic", dict(backend="pool", num_workers=workers))):
        base = make_base_world(chunk_len=1, **kwargs)
        try:
            world1 = SettingWorld(base, "training")
            ref = expert_rollouts(world1, key, episodes, steps, episodes)
            out[f"{name}: same call again"] = first_difference(ref, expert_rollouts(world1, key, episodes, steps, episodes))
            out[f"{name}: batches of {episodes // 2}"] = first_difference(
                ref, expert_rollouts(world1, key, episodes, steps, episodes // 2))
        finally:
            base.close()
    return out


def replay(policy_stem: str, episodes: int = 8, particles: int = 16, backend: str = "local") -> list[dict]:
    """Clone replay with a trained policy: per episode, executed == imagined (all state leaves, bit for
    bit) and the distance (m) between the executed and the imagined cube position after 10 chunks."""
    import psmc
    from policies.cache import load_policy
    from worldmodels.maniskill.settings import SettingWorld, make_base_world

    policy, _ = load_policy(policy_stem)
    base = make_base_world(backend=backend, chunk_len=8)
    rows = []
    try:
        world = SettingWorld(base, "training")
        cfg = psmc.PowerSMCConfig(num_particles=particles)  # Table A1 but N
        plan = jax.jit(psmc.power_smc, static_argnums=(4,))
        cube = base.layout.slice_of("cube")
        for e in range(episodes):
            s0 = world.reset(jax.random.PRNGKey(100 + e))
            out = plan(jax.random.PRNGKey(e), policy, world, s0, cfg)
            s = s0
            for m in range(out.tokens.shape[1]):  # particle 0's ancestral plan, executed
                s, _ = world.step(s, policy.decode(out.tokens[0, m]), jax.random.PRNGKey(0))
            imagined = jax.tree.map(lambda x: x[0], out.final_states)
            same = all(np.array_equal(np.asarray(a), np.asarray(b))
                       for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(imagined)))
            apart = float(np.linalg.norm(np.asarray(s.physics)[cube][:3] - np.asarray(imagined.physics)[cube][:3]))
            rows.append({"episode": e, "identical": same, "cube_apart_m": round(apart, 5)})
    finally:
        base.close()
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=positive_int(), default=8)
    p.add_argument("--steps", type=positive_int(), default=40)
    p.add_argument("--workers", type=positive_int(), default=2)
    p.add_argument("--replay", metavar="POLICY", default=None,
                   help="also replay Power-SMC plans of this cached policy (.npz/.json stem) in the clone")
    p.add_argument("--replay-episodes", type=positive_int(), default=8)
    a = p.parse_args(argv)
    for name, first in measure(a.episodes, a.steps, a.workers).items():
        print(f"{name:32s} first differing step per episode: {json.dumps(first)}", flush=True)
    if a.replay:
        rows = replay(a.replay, a.replay_episodes)
        for r in rows:
            print(json.dumps(r))
        print(f"clone replay (local backend, N=16): executed == imagined in {sum(r['identical'] for r in rows)} "
              f"of {len(rows)} episodes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
