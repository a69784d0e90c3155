"""One setting's closed-loop episodes, in the protocol of a run (``bench.experiment``): the real
environment and the planners' world model of a setting, the warm-up, the per-episode method order,
and the serial loop over a setting's pending episodes. Used by the serial driver
(``bench.experiment.run_experiment``) and by the executors' work units (``bench.executors``), so
neither imports the other's internals.

Order of work within a setting: every method is warmed up (compiled) first, then episodes are
interleaved across methods (episode 0 of every method, then episode 1, ...), so the latency ratios
see the same background load on this shared machine; the method order within an episode is a random
permutation (``episode_order``), so no method always runs after the heaviest.
"""
from __future__ import annotations

import sys
import zlib
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from bench.runner import episode_keys, episode_shape, run_episode, warm_up
from worldmodels.clone import clonable, planner_world


class StopRun(Exception):
    """Raised internally when ``stop_after`` new episodes have been written."""


def progress_bar(total: int, desc: str, enabled: bool):
    return tqdm(total=total, desc=desc, unit="ep", disable=not enabled, dynamic_ncols=True,
                file=sys.stderr, smoothing=0.1, mininterval=0.5)


def episode_order(methods: Sequence[str], seed: int, setting: str, episode: int) -> list[str]:
    """The order in which the methods run ``episode``: a random permutation drawn from (seed,
    setting, episode), so resumed runs repeat it. A fixed or cyclically rotated order would always
    run the same method right after the heaviest planner (cold caches make that episode ~20-30%
    slower on this CPU); random permutations spread such position effects evenly over the methods,
    so they average out of the latency ratio."""
    rng = np.random.default_rng([int(seed) % 2**32, zlib.crc32(setting.encode()), int(episode)])
    return [methods[i] for i in rng.permutation(len(methods))]


def environment_and_model(exp: Any, setting: str) -> tuple[Any, Any]:
    """The real environment of ``setting`` (``world_for_setting`` made clonable: its randomness
    lives in its state) and the planners' world model named by ``exp.world_model``: the environment
    itself (``clone``), the same simulator with redrawn noise (``resampled``), or what
    ``model_world_for_setting`` builds (``learned``)."""
    env = clonable(exp.world_for_setting(setting))
    if exp.model_world_for_setting is not None:
        return env, exp.model_world_for_setting(setting)
    return env, planner_world(env, exp.world_model)


def run_setting(exp: Any, setting: str, pending: Mapping[str, Sequence[int]], planners: Mapping[str, Any],
                warmup_s: dict, status: Callable[[str | None], None] = lambda s: None):
    """Yields the records of ``pending`` (method -> episode indices) of one setting, one finished
    episode at a time, in the order of the protocol above: every method with pending episodes is
    warmed up (compiled) first (seconds into ``warmup_s["setting/method"]``), then episodes run in
    index order, the methods of an episode in ``episode_order``. ``status(text)`` reports progress
    (``None`` once the warm-up is over). Records lack ``session`` (the writer adds it)."""
    world, model_world = environment_and_model(exp, setting)
    steps, _, chunks = episode_shape(world, exp.episode_steps, exp.chunk_len)
    for m in exp.methods:
        if pending.get(m):
            status(f"{setting}: compiling {m}")
            warmup_s[f"{setting}/{m}"] = round(
                warm_up(planners[m], world, exp.policy, model_world=model_world, seed=exp.seed), 3)
    status(None)
    for e in sorted({e for m in exp.methods for e in pending.get(m, ())}):
        keys = episode_keys(exp.seed, setting, e, chunks)
        for m in episode_order(exp.methods, exp.seed, setting, e):
            if e not in pending.get(m, ()):
                continue
            status(f"{setting} / {m}")
            result = run_episode(planners[m], world, exp.policy, keys, replan_every=exp.replan_every,
                                 episode_steps=steps, model_world=model_world)
            yield {"setting": setting, "method": m, "episode": e, "seed": exp.seed, "horizon": steps, **result}
