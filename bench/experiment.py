"""A whole closed-loop study: settings x methods x episodes, resumable, with a progress bar, then the
report (markdown tables, JSON summary, PNG plot). Generic over the world: a run module (bench/toy.py,
bench/maniskill.py) supplies ``world_for_setting``, the policy, the axes and the profile.

Order of work: setting by setting, each in the protocol of ``bench.episodes`` (warm-up, then episodes
interleaved across methods in a random order per episode); with an ``Execution`` (batched episodes,
Ray) through ``bench.executors.run_units`` into the same store.
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib
import os
import platform
import socket
import sys
import uuid
from typing import Any, Callable, Mapping, Sequence

from bench.executors import latency_note, run_units, timing_markdown, timing_summary
from bench.metrics import CONVENTIONS, episode_arrays
from bench.profiles import Profile
from bench.store import RunStore, normalise, write_json_atomic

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
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        known = getattr(self.profile, "all_method_names", self.profile.method_names)
        unknown = [m for m in self.methods if m not in known]
        if unknown:
            raise ValueError(f"methods {unknown} not in profile {self.profile.name!r} (known: {list(known)})")
        for m in self.methods:
            from bench.runner import check_replan_every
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
    import jax
    import numpy as np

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
               "started": datetime.datetime.now().isoformat(timespec="seconds"),
               "selection": {"methods": exp.methods, "settings": exp.settings, "episodes": exp.episodes},
               "warmup_s": {}, "written": 0}
    if already:
        log(f"resuming: {already} episodes already on disk are kept, {total} to run")
    return run_units(exp, store, pending, session, already=already, progress=progress, stop_after=stop_after,
                     log=log, on_episode=on_episode)


# -- report ---------------------------------------------------------------------------------------

def describe_method(name: str, spec: Mapping) -> str:
    kind = spec.get("kind")
    if kind == "decode":
        return f"{name}: T={spec['temperature']:g}"
    if kind == "psmc":
        schedule = (f"adaptive schedule (CESS >= {spec['adaptive_ess']:g} N)" if spec.get("schedule") == "adaptive"
                    else f"{spec['ramp_chunks']} ramp chunks")
        return (f"{name}: N={spec['num_particles']}, P={spec['horizon']}, alpha={spec['alpha']:g}, "
                f"kappa={spec['ess_threshold']:g}, {schedule}, "
                f"ESS check every {spec['resample_every']}, target={spec['target']}")
    if kind == "mh":
        return (f"{name}: P={spec['horizon']}, B={spec['block_size']}, M={spec['num_steps']}, "
                f"alpha={spec['alpha']:g}, T={spec['temperature']:g}")
    return f"{name}: {dict(spec)}"


def machine_line() -> str:
    try:
        import jax

        backend = f"jax {jax.__version__} on {jax.default_backend()}"
    except Exception:  # noqa: BLE001 - the report must still render
        backend = "jax unavailable"
    return f"{os.cpu_count()}-core {platform.machine()} {platform.system()}, {backend}"


WORLD_MODEL_TEXT = {
    "clone": "the environment itself, state and random stream copied: an executed plan unfolds as imagined",
    "resampled": "the same simulator, its random draws redrawn from the planner's keys",
    "learned": "a dynamics model learned from logged transitions, executed in the true environment",
}


def report_header(config: Mapping, methods: Sequence[str], num_resamples: int, sessions: int,
                  horizon: int | None, chunk_len: int | None) -> str:
    """The paragraph printed above every table: scale, protocol, intervals, conventions, machine."""
    methods = [m for m in methods if m in config.get("methods", {})]
    replan = config["replan_every"]
    horizon_text = f"{horizon} low-level steps" if horizon else "the world's horizon"
    chunk_text = f" ({-(-horizon // chunk_len)} chunks of {chunk_len})" if horizon and chunk_len else ""
    planners = [m for m in methods if config["methods"][m]["kind"] != "decode"]
    decoders = [m for m in methods if config["methods"][m]["kind"] == "decode"]
    world_model = config.get("world_model", "resampled")  # folders written before the axis existed
    lines = [
        f"**Run** `{config['run']}`, profile `{config['profile']}` ({config['profile_note']}); seed {config['seed']}.",
        "**Methods**: " + "; ".join(describe_method(m, config["methods"][m]) for m in methods) + ".",
        f"**Protocol**: closed loop, episode horizon {horizon_text}{chunk_text}. "
        + (f"Planners ({', '.join(planners)}) plan from the true state in the world model below and replan "
           f"every {replan} chunk{'s' if replan != 1 else ''}; " if planners else "")
        + (f"decoding methods ({', '.join(decoders)}) sample one chunk from the real observation at every "
           "chunk boundary. " if decoders else "")
        + "Episode i has the same initial state and environment noise for every method.",
        f"**World model** of the planners: `{world_model}` ({WORLD_MODEL_TEXT.get(world_model, world_model)}).",
        f"**Intervals**: 95% percentile bootstrap over episodes ({num_resamples} resamples, paired across "
        "methods within a setting, stratified over settings); axis rows are means over their settings, "
        "the OOD average is axis-balanced.",
        "**Conventions**: " + CONVENTIONS.format(horizon=horizon or "T") + " Latency is measured in one "
        "process per run" + (f"; these results come from {sessions} processes (resumed)" if sessions > 1 else "")
        + ".",
        f"**Machine**: {machine_line()}; {datetime.date.today().isoformat()}.",
    ]
    return "\n".join(lines)


def build_report(exp: Experiment, store: RunStore, num_resamples: int = 2000, make_plot: bool = True,
                 level: float = 0.95) -> str:
    """Reads the selection's episodes from ``store`` and writes DIR/results.md, DIR/summary.json and
    DIR/summary.png; returns the markdown."""
    from bench.summary import summarize
    from bench.tables import report_markdown

    cells = {}
    horizon = chunk_len = None
    sessions = set()
    diagnostics: dict = {}
    by_method: dict = {}
    for s in exp.settings:
        for m in exp.methods:
            records = store.load(s, m, range(exp.episodes))
            by_method.setdefault(m, []).extend(records)
            if records:
                cells[(s, m)] = episode_arrays(records)
                for r in records:
                    for k, v in r.get("diagnostics", {}).items():
                        diagnostics.setdefault(m, {}).setdefault(k, []).append(float(v))
                    diagnostics.setdefault(m, {}).setdefault("plans per episode", []).append(float(r["num_plans"]))
                horizon = horizon or int(records[0].get("horizon", 0)) or None
                sessions.update(r.get("session") for r in records)
    chunk_len = exp.chunk_len or store.config.get("world", {}).get("chunk_len")
    axes = exp.selected_axes()
    summary = summarize(cells, axes, exp.methods, baseline="baseline", num_resamples=num_resamples,
                        level=level, seed=exp.seed)

    timing = timing_summary(by_method)  # serial latency subset vs batched episodes (bench.executors)
    header = report_header(store.config, exp.methods, num_resamples, len(sessions), horizon, chunk_len)
    if latency_note(timing):
        header += "\n" + latency_note(timing)
    world_model = store.config.get("world_model", "resampled")
    markdown = report_markdown(summary, header, title=f"Closed-loop benchmark: {exp.run} ({exp.profile.name}, "
                                                      f"world model {world_model})")
    markdown += "\n" + diagnostics_markdown(diagnostics)
    if timing_markdown(timing):
        markdown += "\n" + timing_markdown(timing)
    out = store.out_dir
    tmp = os.path.join(out, f".results.md.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(markdown)
    os.replace(tmp, os.path.join(out, "results.md"))
    summary_json = summary_to_json(summary, world_model)
    summary_json["diagnostics"] = {m: {k: sum(v) / len(v) for k, v in by_key.items()}
                                   for m, by_key in diagnostics.items()}
    summary_json["replan_every"] = store.config.get("replan_every")
    summary_json["profile"] = store.config.get("profile")
    summary_json["timing"] = timing
    write_json_atomic(os.path.join(out, "summary.json"), summary_json)
    if make_plot and cells:
        from bench.plot import plot_summary

        plot_summary(summary, os.path.join(out, "summary.png"),
                     title=f"{exp.run} / {exp.profile.name}: 95% bootstrap intervals")
    return markdown


DIAGNOSTIC_LABELS = {
    "ess_min_frac": "min ESS / N over the plan's chunks",
    "resamplings": "resamplings per plan",
    "final_exponent": "last chunk's exponent a_{P-1} (adaptive schedule; alpha = reached before the end)",
    "degenerate": "degenerate plans (all weights -inf)",
    "acceptance_rate": "MH acceptance rate",
}


def diagnostics_markdown(diagnostics: Mapping[str, Mapping[str, list]]) -> str:
    """Planner diagnostics averaged over all episodes of the report, one line per method."""
    lines = ["### Planner diagnostics (means over the report's episodes)", ""]
    for m, by_key in diagnostics.items():
        parts = [f"{DIAGNOSTIC_LABELS.get(k, k)} {sum(v) / len(v):.3g}" for k, v in by_key.items()]
        lines.append(f"- {m}: " + "; ".join(parts))
    return "\n".join(lines) + "\n"


def summary_to_json(summary, world_model: str | None = None) -> dict:
    """summary.json's estimates (``Summary.to_json``) and the run's world model."""
    return {"world_model": world_model, **summary.to_json()}