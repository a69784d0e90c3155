"""A whole closed-loop study: settings x methods x episodes, resumable, with a progress bar, then the
report (markdown tables, JSON summary, PNG plot). Generic over the world: a run module (bench/toy.py,
bench/maniskill.py) supplies ``world_for_setting``, the policy, the axes and the profile.

The report is bench.report's ``build_report``.

Order of work: setting by setting, each in the protocol of ``bench.episodes`` (warm-up, then episodes
interleaved across methods in a random order per episode); with an ``Execution`` (batched episodes,
Ray) through ``bench.executors.run_units`` into the same store.
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib
import os
import socket
import sys
import uuid
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from bench.executors import run_units
from bench.profiles import Profile
from bench.report import build_report, machine_line
from bench.runner import check_replan_every
from bench.store import RunStore, normalise
from policies.validate import check_fields

FORMAT_VERSION = 1


@dataclasses.dataclass
class Experiment:
    run: str                                  # the subcommand, e.g. "toy"
    profile: Profile
    methods: tuple[str, ...]                  # selection, in table order
    settings: tuple[str, ...]                 # selection, in table order
    axes: Mapping[str, Sequence[str]]         # axis -> settings (all of the world's settings)
    episodes: int                             # episodes 0 .. episodes-1 per setting and method
    seed: int
    replan_every: int
    world_model: str = "clone"                # the planners' world model (worldmodels.clone.WORLD_MODELS)
    world_for_setting: Callable[[str], Any] | None = None  # the real environment of a setting
    policy: Any = None
    world_info: Mapping | None = None         # what identifies the world (name, horizon, version)
    policy_info: Mapping | None = None        # what identifies the policy (e.g. weights hash)
    model_world_for_setting: Callable[[str], Any] | None = None  # planner's model (default: from world_model)
    episode_steps: int | None = None          # override of world.episode_steps (worlds without it)
    chunk_len: int | None = None              # override of world.chunk_len
    execution: Any = None                     # how to run (bench.executors.Execution); None: serial, here

    def __post_init__(self):
        # a seed: the report's numpy seed sequences refuse < 0, PRNGKey keeps 32 bits
        check_fields(self, positive_ints=("episodes",), seeds=("seed",))
        known = self.profile.all_method_names
        unknown = [m for m in self.methods if m not in known]
        if unknown:
            raise ValueError(f"methods {unknown} not in profile {self.profile.name!r} (known: {list(known)})")
        for m in self.methods:
            check_replan_every(self.replan_every, self.profile.method(m).plan_chunks, m)

    def selected_axes(self) -> dict[str, tuple[str, ...]]:
        chosen = set(self.settings)
        out = {a: tuple(s for s in ss if s in chosen) for a, ss in self.axes.items()}
        listed = {s for ss in out.values() for s in ss}
        extra = tuple(s for s in self.settings if s not in listed)
        if extra:
            out["other"] = extra
        return {a: ss for a, ss in out.items() if ss}


def pytree_fingerprint(tree: Any) -> str:
    """sha256 (first 16 hex) of a pytree's structure and leaf bytes: identifies policy weights."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h = hashlib.sha256(str(treedef).encode())
    for leaf in leaves:
        arr = np.asarray(leaf)
        h.update(str((arr.dtype, arr.shape)).encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def run_config(exp: Experiment) -> dict:
    """What fixes each episode's result; stored as DIR/config.json and compared on --resume.

    The selection (--settings, --episodes) is not part of it, and methods are compared by name
    (``RunStore.open``): an episode's result does not depend on which other episodes run, so a
    resumed run may add episodes, settings or methods.
    """
    return normalise({
        "format": FORMAT_VERSION,
        "run": exp.run,
        "profile": exp.profile.name,
        "profile_note": exp.profile.note,
        "seed": exp.seed,
        "replan_every": exp.replan_every,
        "world_model": exp.world_model,
        "methods": {m: exp.profile.method(m).to_json() for m in exp.methods},
        "world": dict(exp.world_info or {}),
        "policy": dict(exp.policy_info or {}),
    })


def run_experiment(exp: Experiment, store: RunStore, progress: bool = True, stop_after: int | None = None,
                   log: Callable[[str], None] = lambda s: print(s, file=sys.stderr),
                   on_episode: Callable[[dict], None] | None = None) -> dict:
    """Runs every missing (setting, method, episode) of the selection and writes each as it finishes.

    Episodes already in ``store`` are skipped (never repeated). ``stop_after``: stop cleanly after
    that many new episodes (time-boxed runs, and the tests' simulated kill). Returns counts and the
    warm-up seconds per (setting, method). ``on_episode(record)`` is called after each episode is on
    disk (an exception raised there aborts the run like a crash would). Every run is a run of work
    units (``bench.executors.run_units``): ``exp.execution`` (``bench.executors.Execution``: batched
    episodes, a Ray cluster) says how; None is the default execution, one serial unit per setting in
    this process (the methods interleaved per episode, ``bench.episodes.run_setting``).
    """
    pending = {(s, m): [e for e in range(exp.episodes) if e not in store.finished(s, m)]
               for s in exp.settings for m in exp.methods}
    total = sum(len(v) for v in pending.values())
    already = len(exp.settings) * len(exp.methods) * exp.episodes - total
    session = {"session": uuid.uuid4().hex[:12], "pid": os.getpid(), "host": socket.gethostname(),
               "machine": machine_line(), "started": datetime.datetime.now().isoformat(timespec="seconds"),
               "selection": {"methods": exp.methods, "settings": exp.settings, "episodes": exp.episodes},
               "warmup_s": {}, "written": 0}
    if already:
        log(f"resuming: {already} episodes already on disk are kept, {total} to run")
    return run_units(exp, store, pending, session, already=already, progress=progress, stop_after=stop_after,
                     log=log, on_episode=on_episode)


def run_and_report(exp: Experiment, out: str, args: Any, report: Callable[[Experiment, RunStore], str] | None = None,
                   files: Sequence[str] = ("results.md", "summary.json", "summary.png")) -> dict:
    """A run's command: opens ``out`` (``--resume``), runs the missing episodes (``--stop-after``,
    ``--no-progress``), builds the report (``report(exp, store) -> markdown``; default bench.report's
    ``build_report`` with ``--bootstrap`` / ``--no-plot``), prints it and a line of counts. Returns the counts."""
    if report is None:
        report = lambda e, store: build_report(e, store, num_resamples=args.bootstrap,  # noqa: E731
                                               make_plot=not args.no_plot)
    with RunStore.open(out, run_config(exp), resume=args.resume) as store:
        stats = run_experiment(exp, store, progress=not args.no_progress, stop_after=args.stop_after)
        markdown = report(exp, store)
    print(markdown)
    written = [f for f in files if not (args.no_plot and f.endswith(".png"))]  # name only what was written
    print(f"bench {exp.run}: {stats['written']} episodes run, {stats['skipped']} kept from disk, "
          f"{stats['pending']} still missing; results in {out}/{', '.join(written)}", file=sys.stderr)
    return stats
