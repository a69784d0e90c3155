"""``python -m bench metaworld``: the closed-loop benchmark on Meta-World v3 tasks (MuJoCo, an exact clone).

World: ``worldmodels.metaworld`` (MT1, goal visible), settings from physical descriptions
(``worldmodels.metaworld.sim``: training = the MT1 training distribution; execution: unseen object and
goal positions outside the training ranges, an unseen robot start, a mid-episode object reposition;
dynamics: a heavy object, a slippery object), on the shared executors (a worker pool by default).
The planners' world model (``--world-model``) is the simulator restored bit for bit to the real state
with the episode's random stream (``clone``, default: the reposition target is the environment's) or
with that stream redrawn from the planner's keys (``resampled``). Settings are keyed ``task/setting``.
Policy: one multi-task chunk policy over the tasks (``policies.metaworld_policy``, the task one-hot as
its instruction), BC from Meta-World's scripted experts + DAgger, cached under --policy-cache.
Methods, metrics, tables, intervals, plot and resume are the generic ones of ``bench.experiment``;
the report has the pooled tables (axes over all tasks) and one table per task.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from bench.experiment import pytree_fingerprint, run_and_report
from bench.names import TASK_SEP, folder_setting  # "task.setting" in run folders, "task/setting" in summary.json
from bench.options import (add_policy_options, add_run_options, check_backend_options, experiment_from_args,
                           probe_ray_cluster, split_names)
from bench.profiles import PAPER_MH, PAPER_PSMC, SIMULATOR_SMOKE, table_a1
from bench.report import run_report, summary_to_json
from bench.store import normalise, write_json_atomic, write_text_atomic
from bench.summary import summarize
from bench.tables import report_markdown
from policies.metaworld_policy import MetaWorldTrainConfig, load_or_train, random_chunk_policy
from policies.validate import positive_int
from worldmodels.metaworld import make_world, sim as mw
from worldmodels.metaworld.sim import task_names
from worldmodels.metaworld.world import CHUNK_LEN, DEFAULT_EPISODE_STEPS, EPISODE_STEPS

DEFAULT_TASKS = ("pick-place-v3", "push-v3", "drawer-open-v3")
AXES_OF = {"training": ["training"],
           "execution": ["unseen_position", "unseen_robot_init", "mid_episode_reposition"],
           "dynamics": ["heavy_object", "slippery_object"]}
SETTINGS = tuple(s for ss in AXES_OF.values() for s in ss)
NO_FREE_OBJECT = ("drawer-open-v3", "button-press-topdown-v3")  # no mid-episode reposition (nothing to move)
DEFAULT_WORKERS = 2  # --workers: simulators per task of the pool and ray backends
QUICK_EPISODES = 8


QUICK = table_a1("quick", QUICK_EPISODES, f"quick scale: {QUICK_EPISODES} episodes per setting and method (paper: "
                 f"128), planners at Table A1 (psmc N={PAPER_PSMC['num_particles']}, P=10; mh M={PAPER_MH['num_steps']})")
PAPER = table_a1("paper", 128, "paper scale: 128 episodes per setting and method, Table A1 settings (psmc N=64, P=10; "
                 "mh M=64)")
SMOKE = SIMULATOR_SMOKE
PROFILES = {p.name: p for p in (QUICK, PAPER, SMOKE)}


def axes_for(tasks) -> dict:
    """axis -> ["task.setting", ...] over ``tasks`` (drawer-like tasks have no reposition)."""
    return {a: [f"{t}{TASK_SEP}{s}" for t in tasks for s in ss
                if not (s == "mid_episode_reposition" and t in NO_FREE_OBJECT)]
            for a, ss in AXES_OF.items()}


def public_key(name: str, tasks) -> str:
    """"task.setting" -> "task/setting" (the summary.json key); other names (methods: "lt0.25") unchanged."""
    task, _, setting = name.partition(TASK_SEP)
    return f"{task}/{setting}" if task in tasks and setting in SETTINGS else name


def rekey(obj, tasks):
    """summary.json with every internal setting name written "task/setting"."""
    if isinstance(obj, dict):
        return {public_key(k, tasks) if isinstance(k, str) else k: rekey(v, tasks) for k, v in obj.items()}
    if isinstance(obj, list):
        return [public_key(x, tasks) if isinstance(x, str) else rekey(x, tasks) for x in obj]
    return obj


DESCRIPTION = __doc__ + """
Examples:
  python -m bench metaworld --profile quick --out results/metaworld-quick
  python -m bench metaworld --profile quick --out results/metaworld-quick --resume
  python -m bench metaworld --profile paper --tasks pick-place-v3 --settings training execution --stop-after 200 --resume
  python -m bench metaworld --profile quick --world-model resampled --settings mid_episode_reposition
  python -m bench metaworld --out results/metaworld-quick --report-only
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    shown = {a: [public_key(s, DEFAULT_TASKS) for s in ss] for a, ss in axes_for(DEFAULT_TASKS).items()}  # task/setting
    add_run_options(parser, run="metaworld", profiles=PROFILES, default_profile="quick", axes=shown)
    add_policy_options(parser, what="Meta-World multi-task policy",
                       trained_where="collected and trained there (~15-20 min on 2 cores)")
    parser.add_argument("--tasks", nargs="+", action="extend", metavar="T", default=None,
                        help=f"Meta-World v3 tasks (default: {' '.join(DEFAULT_TASKS)}; the trained policy knows these). "
                             "--settings then takes setting names (training, unseen_position, ...), axis names or "
                             "task/setting keys.")
    parser.add_argument("--backend", choices=("pool", "local", "ray"), default="pool",
                        help="where the simulators step (make_world's backend, worldmodels.executors; where the episodes run is "
                             "--executor): pool = --workers processes per task "
                             "(default), local = one env per task in this process, ray = --workers Ray actors per task.")
    parser.add_argument("--workers", type=positive_int(), default=None, metavar="W",
                        help=f"simulators per task of the pool and ray backends (default {DEFAULT_WORKERS}).")
    parser.set_defaults(_parser=parser)


def _task_list(parser, given) -> tuple:
    if not given:
        return DEFAULT_TASKS
    tasks = split_names(given)
    if not tasks:  # e.g. "--tasks ,"
        parser.error("argument --tasks: no task selected")
    known = task_names()
    for t in tasks:
        if t not in known:
            parser.error(f"argument --tasks: unknown Meta-World v3 task {t!r}")
    return tuple(dict.fromkeys(tasks))


def _expand_settings(parser, args, tasks, axes) -> None:
    """Plain setting names and axis names apply to every task (``axes``: ``axes_for(tasks)``): rewrite them into the
    run folder's task.setting keys.
    Any other name is refused here, as typed, with the task/setting keys that the help lists (an empty list, e.g. a
    setting none of the tasks has, is refused by ``expand_names``)."""
    if not args.settings:
        return
    out = []
    keys = [k for ss in axes.values() for k in ss]
    for item in split_names(args.settings):
        if item in SETTINGS:
            out += [k for k in keys if k.endswith(TASK_SEP + item)]
        elif folder_setting(item) in keys or item in axes or item == "all":
            out.append(folder_setting(item))
        else:
            choices = dict.fromkeys([*(public_key(k, tasks) for k in keys), *SETTINGS, *axes, "all"])
            parser.error(f"argument --settings: unknown name {item!r} (choose from {', '.join(choices)})")
    args.settings = out


_BASES: dict = {}  # (task, backend, workers) -> MetaWorldWorld, per process (the driver, or a Ray worker)


class WorldForSetting:
    """``exp.world_for_setting``: "task.setting" -> the task's world under that setting with the task
    one-hot as instruction. Picklable (``--executor ray`` ships it to Ray workers, which then build
    their own simulators); simulators are built lazily, once per process and task."""

    def __init__(self, policy_tasks, backend: str, workers: int):
        self.policy_tasks, self.backend, self.workers = tuple(policy_tasks), backend, int(workers)

    def base(self, task):
        key = (task, self.backend, self.workers)
        if key not in _BASES:
            _BASES[key] = make_world(task, "training", backend=self.backend, num_workers=self.workers)
        return _BASES[key]

    def __call__(self, key: str):
        task, setting = key.split(TASK_SEP, 1)
        onehot = np.eye(len(self.policy_tasks), dtype=np.float32)[self.policy_tasks.index(task)]
        return self.base(task).with_setting(setting, instruction=onehot)


def close_worlds() -> None:
    while _BASES:
        _BASES.popitem()[1].close()


def world_info(tasks) -> dict:
    constants = {k: getattr(mw, k) for k in ("OOD_MARGIN", "ROBOT_INIT_XY", "ROBOT_INIT_Z", "REPOSITION_STEP",
                                             "REPOSITION_MIN_DIST", "HEAVY_FACTOR", "SLIPPERY_FRICTION")}
    return {"name": "metaworld", "tasks": list(tasks), "chunk_len": CHUNK_LEN,
            "episode_steps": {t: EPISODE_STEPS.get(t, DEFAULT_EPISODE_STEPS) for t in tasks},
            "settings": constants, "state_sizes": dict.fromkeys(tasks), "version": "metaworld-settings-1"}


def per_task_reports(exp, report, world_model: str, tasks, num_resamples: int) -> tuple[str, dict]:
    """One table per task (its settings, axes within the task) and their summary blocks, from the pooled
    report's episodes (``bench.report.RunReport``)."""
    md, js = [], {}
    for t in tasks:
        axes = {a: tuple(s for s in ss if s.startswith(t + TASK_SEP) and s in exp.settings)
                for a, ss in exp.axes.items()}
        axes = {a: ss for a, ss in axes.items() if ss}
        cells = {(s, m): v for (s, m), v in report.cells.items() if any(s in ss for ss in axes.values())}
        if not cells:
            continue
        summary = summarize(cells, axes, exp.methods, baseline="baseline", num_resamples=num_resamples,
                            seed=exp.seed)
        md.append(report_markdown(summary, f"Task `{t}` alone (its settings; the same episodes as above).",
                                  title=f"Per task: {t}"))
        js[t] = summary_to_json(summary, world_model)
    return "\n".join(md), js


def pooled_and_per_task_report(exp, store, tasks, args) -> str:
    """The run's report (bench.report's ``run_report``: the pooled tables, axes over all tasks) with one
    table per task added to results.md and summary.json, and summary.json keyed "task/setting"."""
    report = run_report(exp, store, num_resamples=args.bootstrap, make_plot=not args.no_plot)
    task_md, task_js = per_task_reports(exp, report, store.config["world_model"], tasks, args.bootstrap)
    markdown = report.markdown + "\n" + task_md
    write_text_atomic(os.path.join(store.out_dir, "results.md"), markdown)
    summary = {**normalise(report.summary_json), "per_task": task_js}
    write_json_atomic(os.path.join(store.out_dir, "summary.json"), rekey(summary, tasks))
    return markdown


def main(args: argparse.Namespace) -> int:
    parser = args._parser
    check_backend_options(parser, args, {"workers": ("pool", "ray")})
    tasks = _task_list(parser, args.tasks)
    axes = axes_for(tasks)
    _expand_settings(parser, args, tasks, axes)
    report = lambda e, store: pooled_and_per_task_report(e, store, tasks, args)  # noqa: E731
    prepared = experiment_from_args(parser, args, run="metaworld", profiles=PROFILES, axes=axes, report=report,
                                    world_info=world_info(tasks))  # a function of --tasks: checked with the folder
    if prepared is None:  # --report-only: the report of the episodes on disk was printed; nothing runs
        return 0
    exp, out = prepared
    if args.backend == "ray":  # the actors join RAY_ADDRESS's cluster only after the policy (15-20 minutes to train)
        probe_ray_cluster(parser, None)

    print(f"bench metaworld: profile {exp.profile.name}: {exp.profile.note}", file=sys.stderr)
    if args.policy_init == "random":
        policy_tasks = tasks
        policy, meta = random_chunk_policy(len(tasks), args.policy_seed), {"train": {"data_hash": None}}
        print("bench metaworld: --policy-init random: untrained weights, a plumbing check only", file=sys.stderr)
    else:
        config = MetaWorldTrainConfig(seed=args.policy_seed)
        policy_tasks = tuple(config.tasks)
        missing = [t for t in tasks if t not in policy_tasks]
        if missing:
            parser.error(f"argument --tasks: the trained policy knows {list(policy_tasks)}, not {missing}")
        print(f"bench metaworld: loading (or training) the policy in {args.policy_cache} ...", file=sys.stderr)
        policy, meta = load_or_train(args.policy_cache, config, verbose=True)
    try:
        exp.world_for_setting = WorldForSetting(policy_tasks, args.backend, args.workers or DEFAULT_WORKERS)
        exp.policy = policy
        exp.policy_info = {"name": f"metaworld_policy ({args.policy_init})", "seed": args.policy_seed,
                           "tasks": list(policy_tasks), "fingerprint": pytree_fingerprint(policy),
                           "data_hash": meta["train"]["data_hash"]}
        run_and_report(exp, out, args, report)
    finally:
        close_worlds()
    return 0


