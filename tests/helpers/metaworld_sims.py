"""Shared simulators for the Meta-World tests: one of each kind per test session (building a
Meta-World env costs ~1-2 s, a pool ~5 s), closed at interpreter exit. Test modules in any folder
(tests/worldmodels, tests/policies, tests/bench) ask for them here, so the whole Meta-World suite pays
each start-up once."""
from __future__ import annotations

import atexit
import functools

import numpy as np


@functools.lru_cache(maxsize=None)
def shared_sim(task: str, seed: int = 0, warm_start: bool = True, restore_py: bool = True):
    """A host ``MetaWorldSim`` (see worldmodels.metaworld.sim)."""
    from worldmodels.metaworld.sim import MetaWorldSim

    sim = MetaWorldSim(task, seed=seed, warm_start=warm_start, restore_py=restore_py)
    atexit.register(sim.close)
    return sim


@functools.lru_cache(maxsize=None)
def shared_world(task: str, backend: str = "local", num_workers: int | None = None):
    """A ``MetaWorldWorld`` (training setting; ``with_setting`` for others) on its own executor."""
    from worldmodels.metaworld import make_world

    world = make_world(task, "training", backend=backend, num_workers=num_workers)
    atexit.register(world.close)
    return world


def expert_trajectory(sim, seed: int, setting: str, steps: int, chunk_len: int = 8):
    """The original: the scripted expert driving ``sim``'s env natively (no restore in between) for
    ``steps`` low-level steps of the episode (seed, setting). Returns the records at every chunk
    boundary (``records[c]``: dict sim float64[1, D], script float32[1, 2], obs float32[1, 39]), the
    actions float32[C, K, 4] and the per-step success flags bool[C, K]."""
    from worldmodels.metaworld.sim import expert_action, expert_for

    expert = expert_for(sim.task)
    rec = sim.reset(seed, setting)
    obs = rec["obs"][0].astype(np.float64)
    records, actions, success = [rec], [], []
    for _ in range(steps // chunk_len):
        acts, succ = [], []
        for _ in range(chunk_len):
            a = expert_action(expert, obs)
            obs, _, _, _, info = sim.env.step(a)
            acts.append(a)
            succ.append(bool(info["success"]))
        records.append(dict(sim=sim.read()[None], script=rec["script"], obs=obs.astype(np.float32)[None]))
        actions.append(np.stack(acts))
        success.append(succ)
    return records, np.stack(actions), np.array(success)


def replay_mismatches(sim, records, actions) -> list[int]:
    """Chunk indices c at which restoring ``records[c]`` into ``sim`` and stepping ``actions[c]`` does
    not reproduce ``records[c + 1]`` bit for bit (sim record and observation)."""
    bad = []
    for c in range(len(actions)):
        rec = records[c]
        out = sim.step({"sim": rec["sim"], "script": rec["script"]}, actions[c][None],
                       {"u": np.full((1, 16, 2), 0.3, np.float32)})
        nxt = records[c + 1]
        if not (np.array_equal(out["sim"], nxt["sim"]) and np.array_equal(out["obs"], nxt["obs"])):
            bad.append(c)
    return bad
