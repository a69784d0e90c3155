"""``python -m bench sweep``: the compute-quality sweep paper.md leaves to future work: a Power-SMC grid
over alpha, N (particles), P (planning horizon) and kappa (ESS threshold) on the toy world, against
the decoding baseline (T=0.6), closed loop.

Every grid point is a method named ``psmc-a<alpha>-N<N>-P<P>-k<kappa>`` (the other Power-SMC fields
are Table A1's: 7 ramp chunks, ESS check every 2 chunks, target policy), with the suffix
``-adaptive`` for the adaptive exponent schedule (``--schedule adaptive``: psmc.schedule, conditional
ESS kept >= 0.5 N; ramp_chunks unused); the run is an ordinary
benchmark run (``bench.experiment``: common random numbers, one JSON per finished episode, written as
it goes, ``--resume`` after a kill, ``--stop-after``, the executors of ``bench.executors``: batched
episodes, Ray). A resumed sweep may add grid points or episodes: methods are compared by name.

Compilation: alpha and kappa are traced leaves of ``psmc.PowerSMCConfig``, so the planner (and a
batched episode program) compiles once per (N, P) shape and is reused for the whole alpha x kappa
grid (tested with ``chex.assert_max_traces``).

Output in --out: the benchmark's results.md / summary.json (every grid point as a method), and
``sweep.md`` (one row per grid point: planner cost, and the paired differences to the baseline with
95% bootstrap intervals on the training axis and the axis-balanced OOD average), ``sweep.json`` and
``sweep.png`` (success_once / success_at_end / Actions against planner cost: chunk propagations per
episode and wall seconds per episode).

Planner cost: propagations = plans x N x P chunk steps of the world model per episode (decoding: 0,
it samples one chunk from the real observation); wall seconds per episode = the batch's wall clock
shared among its episodes for batched episodes (throughput), else the episode's own wall clock.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Mapping, Sequence

from bench.experiment import Experiment, run_and_report
from bench.methods import MethodSpec
from bench.metrics import METRIC_LABELS
from bench.names import TRAINING_AXIS, axis_label
from bench.options import (add_execution_options, add_output_options, add_policy_options, add_settings_option,
                           check_run_folder, execution_from_args, expand_names)
from bench.plot import save_figure
from bench.profiles import ADAPTIVE, PAPER_PSMC, Profile, decoders
from bench.report import episode_seconds, run_report
from bench.store import RunFolderError, RunStore, write_json_atomic, write_text_atomic
from bench.summary import DIFFERENCE_METRICS, OOD_AVERAGE, estimate_json, summarize
from bench.tables import MISSING, format_or_missing, markdown_table
from bench.toy import attach_toy_world, load_policy, toy_axes
from policies.validate import positive_int, real_in

DESCRIPTION = __doc__ + """
Examples:
  python -m bench sweep --alpha 1 2.5 8 --particles 16 64 --episodes 16 --out results/sweep-small
  python -m bench sweep --alpha 1 1.5 2.5 4 8 --particles 8 16 64 256 --settings training vision semantic \\
      execution --episodes 16 --batch-episodes 16 --out results/sweep-toy
  python -m bench sweep --out results/sweep-toy --resume ...        # after a kill: the same options
  python -m bench sweep --out results/sweep-toy --report-only ...   # tables and plot from disk
"""

BASELINE = decoders()[0]  # decoding at T = 0.6, every benchmark's baseline
FIXED = {k: v for k, v in PAPER_PSMC.items() if k not in ("num_particles", "horizon", "alpha", "ess_threshold")}
SWEEP_NOTE = ("Power-SMC sweep: grid points psmc-a<alpha>-N<N>-P<P>-k<kappa> (other fields Table A1: "
              f"{', '.join(f'{k}={v}' for k, v in sorted(FIXED.items()))}) vs decoding T=0.6")
DEFAULT_EPISODES = 16


def _num(x: float) -> str:
    return f"{float(x):g}"


SCHEDULES = ("ramp", "adaptive")


def grid_name(alpha: float, particles: int, horizon: int, kappa: float, schedule: str = "ramp") -> str:
    suffix = "" if schedule == "ramp" else f"-{schedule}"
    return f"psmc-a{_num(alpha)}-N{int(particles)}-P{int(horizon)}-k{_num(kappa)}{suffix}"


def grid_methods(alphas: Sequence[float], particles: Sequence[int], horizons: Sequence[int],
                 kappas: Sequence[float], schedules: Sequence[str] = ("ramp",)) -> tuple[MethodSpec, ...]:
    """The grid's Power-SMC methods, ordered by (P, N, schedule, kappa, alpha): consecutive methods share
    a compiled program. alpha and kappa are stored as Python floats (traced leaves of one dtype: no
    retrace between them)."""
    return tuple(MethodSpec.power_smc(grid_name(a, n, p, k, schedule), num_particles=int(n), horizon=int(p),
                                      alpha=float(a), ess_threshold=float(k), **FIXED,
                                      **(ADAPTIVE if schedule == "adaptive" else {}))
                 for p in horizons for n in particles for schedule in schedules for k in kappas for a in alphas)


def sweep_profile(methods: Sequence[MethodSpec], episodes: int, replan_every: int) -> Profile:
    """A Profile holding the baseline and the grid; its name and note do not depend on the grid, so a
    resumed sweep may add grid points."""
    return Profile(name="sweep", episodes=episodes, methods=(BASELINE, *methods), replan_every=replan_every,
                   note=SWEEP_NOTE)


# -- options --------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    axes = toy_axes()
    g = parser.add_argument_group("grid (any subset; a dimension not given holds Table A1's value)")
    g.add_argument("--alpha", nargs="+", action="extend", type=real_in(0.0, 1e6, low_open=True),
                   default=None, metavar="A", help=f"power exponents alpha > 0 (default {PAPER_PSMC['alpha']}).")
    g.add_argument("--particles", nargs="+", action="extend", type=positive_int(), default=None,
                   metavar="N", help=f"particle counts N >= 1 (default {PAPER_PSMC['num_particles']}).")
    g.add_argument("--horizon", nargs="+", action="extend", type=positive_int(), default=None, metavar="P",
                   help=f"planning horizons P in chunks (default {PAPER_PSMC['horizon']}).")
    g.add_argument("--ess-threshold", nargs="+", action="extend", type=real_in(0.0, 1.0),
                   default=None, metavar="K",
                   help=f"ESS thresholds kappa in [0, 1] (default {PAPER_PSMC['ess_threshold']}).")
    g.add_argument("--schedule", nargs="+", action="extend", choices=SCHEDULES, default=None, metavar="SCHEDULE",
                   help="exponent schedules: ramp (Table A1's fixed ramp, default) and/or adaptive (the largest "
                        f"exponent keeping the conditional ESS >= {ADAPTIVE['adaptive_ess']} N).")
    add_settings_option(parser, axes)
    parser.add_argument("--episodes", type=positive_int(), default=DEFAULT_EPISODES, metavar="E",
                        help=f"episodes per setting and grid point, indices 0..E-1 (default {DEFAULT_EPISODES}).")
    parser.add_argument("--replan-every", type=positive_int(), default=None, metavar="R",
                        help="chunks executed per plan (default: the smallest --horizon: one plan per P chunks).")
    parser.add_argument("--world-model", choices=("clone", "resampled"), default="clone",
                        help="the planners' world model (default clone: the environment itself, paper.md's setting).")
    add_output_options(parser, default_out="results/sweep-toy", out_help="output folder (default results/sweep-toy).",
                       resume_help="continue the sweep in --out (finished episodes are kept; grid points and episodes "
                                   "may be added; a grid point whose parameters differ is refused).")
    add_execution_options(parser)
    add_policy_options(parser, what="toy policy", trained_where="trained there")
    parser.set_defaults(_parser=parser)


def resolve(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """(methods, settings, replan_every) from the options; parser.error on a bad combination."""
    alphas = args.alpha or [PAPER_PSMC["alpha"]]
    particles = args.particles or [PAPER_PSMC["num_particles"]]
    horizons = args.horizon or [PAPER_PSMC["horizon"]]
    kappas = args.ess_threshold if args.ess_threshold is not None else [PAPER_PSMC["ess_threshold"]]
    schedules = args.schedule or ["ramp"]
    for option, values in (("--alpha", alphas), ("--particles", particles), ("--horizon", horizons),
                           ("--ess-threshold", kappas), ("--schedule", schedules)):
        if len(set(values)) != len(values):
            parser.error(f"argument {option}: repeated value in {values}")
    replan = args.replan_every if args.replan_every is not None else min(horizons)
    if replan > min(horizons):
        parser.error(f"argument --replan-every: {replan} exceeds the smallest --horizon ({min(horizons)})")
    axes = toy_axes()
    settings = expand_names(parser, "--settings", args.settings, [s for ss in axes.values() for s in ss], axes)
    return grid_methods(alphas, particles, horizons, kappas, schedules), settings, replan


# -- report ---------------------------------------------------------------------------------------

def planner_cost(spec: Mapping, records: Sequence[Mapping]) -> dict:
    """Propagations and wall seconds per episode of one method's records (see the module doc; an
    episode's seconds are bench.report's ``episode_seconds``)."""
    plans = [int(r["num_plans"]) for r in records]
    per_plan = int(spec["num_particles"]) * int(spec["horizon"]) if spec.get("kind") == "psmc" else 0
    walls = [w for w in map(episode_seconds, records) if w is not None]
    serial = [float(r["wall_s"]) for r in records if r.get("wall_s") is not None]
    return {"propagations": per_plan * sum(plans) / len(plans) if plans else None,
            "wall_s": sum(walls) / len(walls) if walls else None,
            "latency_s": sum(serial) / len(serial) if serial else None, "episodes": len(records)}


def sweep_rows(summary, config: Mapping, costs: Mapping, splits: Sequence[str]) -> list[dict]:
    """One dict per method (baseline first): parameters, cost, absolute values and paired differences
    (method - baseline) per split ("training" or an axis, or "ood_average")."""
    rows = []
    for m in summary.methods:
        spec = config["methods"][m]
        row = {"method": m, "kind": spec["kind"], **{k: spec.get(k) for k in
                                                    ("alpha", "num_particles", "horizon", "ess_threshold")},
               "schedule": spec.get("schedule", "ramp") if spec["kind"] == "psmc" else None,
               **costs[m], "values": {}, "differences": {}}
        for split in splits:
            vals, diffs = summary.values(split), summary.paired(split)
            row["values"][split] = {k: estimate_json(vals.get(m, {}).get(k)) for k in DIFFERENCE_METRICS}
            row["differences"][split] = {k: estimate_json(diffs.get(m, {}).get(k)) for k in DIFFERENCE_METRICS}
        rows.append(row)
    return rows


def _fmt_diff(d: Mapping | None, digits: int) -> str:
    if d is None:
        return MISSING
    return f"{d['value']:+.{digits}f} [{d['low']:+.{digits}f}, {d['high']:+.{digits}f}]"


SPLIT_LABELS = {"training": "Training", "ood_average": "OOD avg."}
DIFFERENCE_DIGITS = (("success_once", 3), ("success_at_end", 3), ("actions", 1))


def sweep_markdown(rows: Sequence[Mapping], splits: Sequence[str], header: str) -> str:
    label = {s: SPLIT_LABELS.get(s, axis_label(s)) for s in splits}
    cols = [f"{label[s]} {c}" for s in splits for c in ("S@once", "ΔS@once", "ΔS@end", "ΔActions")]
    table = []
    for r in rows:
        cells = []
        for s in splits:
            v = r["values"][s]["success_once"]
            cells.append(format_or_missing(v and v["value"], "{:.3f}"))
            cells += ["" if r["kind"] == "decode" else _fmt_diff(r["differences"][s][k], digits)
                      for k, digits in DIFFERENCE_DIGITS]
        table.append([r["method"], *(format_or_missing(r[k], p) for k, p in (
            ("alpha", "{:g}"), ("num_particles", "{}"), ("horizon", "{}"), ("ess_threshold", "{:g}"),
            ("propagations", "{:.0f}"), ("wall_s", "{:.4f}"), ("latency_s", "{:.4f}"))), *cells])
    lines = ["## Power-SMC sweep vs decoding (T=0.6)", "", header, ""] + markdown_table(
        ["Method", "alpha", "N", "P", "kappa", "propagations / ep", "s / ep", "latency s / ep", *cols], table)
    return "\n".join(lines) + "\n"


def schedule_pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """(ramp, adaptive) method names of the grid points run with both schedules."""
    return [(m[: -len("-adaptive")], m) for m in methods
            if m.endswith("-adaptive") and m[: -len("-adaptive")] in methods]


def schedule_markdown(rows: Sequence[Mapping], splits: Sequence[str]) -> str:
    """The adaptive schedule against the fixed ramp at the same grid point, on the same episodes."""

    def ratio(a, b):
        return MISSING if a is None or not b else f"{a / b:.2f}"

    lines = ["## Adaptive exponent schedule vs the fixed ramp (same grid point, same episodes)", "",
             "Δ = adaptive minus ramp, 95% paired percentile bootstrap as above; cost ratio = s / ep of "
             "adaptive over ramp (latency: the serial episodes).", ""] + markdown_table(
        ["Grid point", "N", "cost ratio (s / ep)", "latency ratio",
         *(f"{SPLIT_LABELS.get(s, axis_label(s))} {k}" for s in splits for k in ("ΔS@once", "ΔS@end", "ΔActions"))],
        [[r["ramp"], r["num_particles"], ratio(r["wall_s"], r["ramp_wall_s"]),
          ratio(r["latency_s"], r["ramp_latency_s"]),
          *(_fmt_diff(r["differences"][s][k], d) for s in splits for k, d in DIFFERENCE_DIGITS)] for r in rows])
    return "\n".join(lines) + "\n"


def plot_sweep(rows: Sequence[Mapping], splits: Sequence[str], path: str, title: str = "") -> str:
    """success_once / success_at_end / actions (rows) against propagations and wall s per episode
    (columns); a line per (alpha, P, kappa) through its N values, a panel line style per split;
    the baseline as a horizontal line per split. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = ("success_once", "success_at_end", "actions")
    costs = (("propagations", "chunk propagations / episode"), ("wall_s", "wall s / episode"))
    base = next((r for r in rows if r["kind"] == "decode"), None)
    grid = [r for r in rows if r["kind"] == "psmc"]
    lines: dict = {}
    for r in grid:
        lines.setdefault((r["alpha"], r["horizon"], r["ess_threshold"], r["schedule"]), []).append(r)
    styles = ["-", "--", ":", "-."]
    cmap = plt.get_cmap("viridis")
    fig, axs = plt.subplots(len(metrics), len(costs), figsize=(11, 3.4 * len(metrics)), squeeze=False)
    for i, metric in enumerate(metrics):
        for j, (cost, cost_label) in enumerate(costs):
            ax = axs[i, j]
            for si, split in enumerate(splits):
                ls = styles[si % len(styles)]
                for li, (key, pts) in enumerate(sorted(lines.items())):
                    pts = sorted((p for p in pts if p[cost] is not None), key=lambda p: p[cost])
                    ests = [p["values"][split][metric] for p in pts]
                    if not pts or any(e is None for e in ests):
                        continue
                    x = [p[cost] for p in pts]
                    y = [e["value"] for e in ests]
                    err = [[e["value"] - e["low"] for e in ests], [e["high"] - e["value"] for e in ests]]
                    color = cmap(li / max(len(lines) - 1, 1))
                    lab = (f"a={key[0]:g}" + (f", P={key[1]}" if len({k[1] for k in lines}) > 1 else "")
                           + (f", k={key[2]:g}" if len({k[2] for k in lines}) > 1 else "")
                           + (f", {key[3]}" if len({k[3] for k in lines}) > 1 else "")
                           + f" ({SPLIT_LABELS.get(split, split)})")
                    ax.errorbar(x, y, yerr=err, ls=ls, marker="o", ms=3, capsize=2, color=color, label=lab)
                if base is not None and base["values"][split][metric] is not None:
                    ax.axhline(base["values"][split][metric]["value"], color="red", ls=ls, lw=1,
                               label=f"baseline T=0.6 ({SPLIT_LABELS.get(split, split)})")
            ax.set_xscale("log")
            ax.set_xlabel(cost_label)
            ax.set_ylabel(METRIC_LABELS[metric])
            if metric.startswith("success"):  # differences are a few points: no 0..1 axis
                ax.set_ylim(top=min(ax.get_ylim()[1], 1.01))
            ax.grid(alpha=0.3)
    axs[0, 0].legend(fontsize=6, ncol=2)
    return save_figure(fig, path, title, dpi=100)


def build_sweep_report(exp, store, num_resamples: int = 2000, make_plot: bool = True) -> str:
    """The benchmark report of the run (results.md, summary.json) and the sweep's own: sweep.md,
    sweep.json and sweep.png in the run folder; returns sweep.md's text."""
    report = run_report(exp, store, num_resamples=num_resamples, make_plot=False)
    summary, cells, axes = report.summary, report.cells, exp.selected_axes()
    costs = {m: planner_cost(store.config["methods"][m], report.records.get(m, [])) for m in exp.methods}
    splits = [k for k in summary.split_keys() if k in (TRAINING_AXIS, OOD_AVERAGE)]
    rows = sweep_rows(summary, store.config, costs, splits)
    counts = sorted({n for by_m in summary.counts.values() for n in by_m.values()})
    header = (f"World `toy`, world model `{store.config['world_model']}`, replan every {store.config['replan_every']} "
              f"chunks, seed {store.config['seed']}; settings: "
              + "; ".join(f"{a}: {', '.join(ss)}" for a, ss in summary.axis_settings.items())
              + f". Episodes per setting and method: {'/'.join(map(str, counts))}. "
              "Δ = grid point minus baseline on the same episodes (common random numbers), 95% percentile "
              f"bootstrap ({num_resamples} resamples, paired within a setting, stratified over settings); "
              "OOD avg. is axis-balanced. Propagations / ep = plans x N x P world-model chunk steps; s / ep = "
              "wall seconds per episode (a batch's wall clock shared among its episodes where batched, else "
              "the episode's own); latency s / ep = the serially run episodes only. "
              f"Machine that ran the episodes: {report.machines}.")
    markdown = sweep_markdown(rows, splits, header)
    schedule_rows = []
    for ramp, adaptive in schedule_pairs(exp.methods):
        paired = summarize({k: v for k, v in cells.items() if k[1] in (ramp, adaptive)}, axes, [ramp, adaptive],
                           baseline=ramp, num_resamples=num_resamples, seed=exp.seed)
        row = sweep_rows(paired, store.config, costs, splits)[1]
        row.update(ramp=ramp, ramp_wall_s=costs[ramp]["wall_s"], ramp_latency_s=costs[ramp]["latency_s"])
        schedule_rows.append(row)
    if schedule_rows:
        markdown += "\n" + schedule_markdown(schedule_rows, splits)
    out = store.out_dir
    write_text_atomic(os.path.join(out, "sweep.md"), markdown)
    write_json_atomic(os.path.join(out, "sweep.json"), {"splits": splits, "rows": rows, "schedules": schedule_rows,
                                                        "axis_settings": {a: list(ss) for a, ss in
                                                                          summary.axis_settings.items()}})
    if make_plot and rows:
        plot_sweep(rows, splits, os.path.join(out, "sweep.png"),
                   title=f"Power-SMC sweep on toy ({store.config['world_model']}): 95% bootstrap intervals")
    return markdown


# -- main -----------------------------------------------------------------------------------------

def make_experiment(parser: argparse.ArgumentParser, args: argparse.Namespace):
    methods, settings, replan = resolve(parser, args)
    profile = sweep_profile(methods, args.episodes, replan)
    return Experiment(run="sweep", profile=profile, methods=profile.method_names, settings=settings,
                      axes=toy_axes(), episodes=args.episodes, seed=args.seed, replan_every=replan,
                      world_model=args.world_model, execution=execution_from_args(parser, args))


def main(args: argparse.Namespace) -> int:
    exp = make_experiment(args._parser, args)
    report = lambda e, store: build_sweep_report(e, store, num_resamples=args.bootstrap,  # noqa: E731
                                                 make_plot=not args.no_plot)
    if args.report_only:
        store = RunStore.open_readonly(args.out, run=exp.run)
        missing = [m for m in exp.methods if m not in store.config["methods"]]
        if missing:  # the grid options select the grid points to report (the run's own, as in the examples)
            raise RunFolderError(f"--report-only: {args.out!r} holds no grid point {missing[0]} (it holds "
                                 f"{', '.join(store.config['methods'])}); give the grid options it was run with")
        print(report(exp, store))
        return 0
    check_run_folder(args.out, exp, args)  # before the policy
    attach_toy_world(exp, load_policy(args, command="bench sweep"), args)
    print(f"bench sweep: {len(exp.methods) - 1} grid points + baseline x {len(exp.settings)} settings x "
          f"{exp.episodes} episodes -> {args.out}", file=sys.stderr)
    run_and_report(exp, args.out, args, report, files=("sweep.md", "sweep.png", "results.md"))
    return 0
