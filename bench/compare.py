"""``python -m bench compare DIR [DIR ...]``: several finished runs side by side (world models, replan
intervals), read from each folder's ``summary.json`` (written by every closed-loop run's report).

Two markdown tables: the values (Success@once / Success@end / Actions per split and method) with
each run's cost (latency ratio to the baseline, plans per episode), and the paired differences
method - baseline with their 95% paired bootstrap intervals, per split. Each row names its run's
world model (clone / resampled / learned), replan interval, profile and episodes per cell, so a
table copied on its own still says in which setting it was measured.

``--across METHOD``: one method across the runs instead, paired episode by episode: each later run's
METHOD minus the first run's, with 95% paired bootstrap intervals (stratified over settings, axes
and OOD average as in every report). Valid where the runs share their episodes (the same seed and
episode indices: initial states and environment noise are then the same), e.g. one lever added per
run; refused when the seeds differ. Pairs exist only on the settings and episodes every run holds (a later
run may cover fewer settings or fewer episodes: its splits are then over those, and the table says which).
With ``--per-setting METRIC``, also a row per paired setting.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from typing import NamedTuple, Sequence

import numpy as np

from bench.bootstrap import Estimate
from bench.metrics import METRIC_LABELS, episode_arrays
from bench.names import folder_setting, method_label, setting_label
from bench.store import CONFIG_NAME, RunFolderError, RunStore, writable_file, write_text_atomic
from bench.summary import OOD_AVERAGE, Summary, summarize
from bench.tables import MISSING, format_difference, markdown_table, split_label

DESCRIPTION = __doc__ + """
Example:
  python -m bench compare results/toy-quick-clone results/toy-quick-resampled results/toy-quick-learned
  python -m bench compare results/learned-a results/learned-b --across psmc   # b's psmc - a's psmc, paired
"""
SPLIT_METRICS = ("success_once", "success_at_end", "actions")


class Run(NamedTuple):
    """One run folder's report: its summary (read back from summary.json), a label naming its setting,
    the rest of summary.json (world_model, replan_every, profile, diagnostics), the folder's config.json
    (run, seed, world, policy: what fixes its episodes) and the folder as given."""

    label: str
    summary: Summary
    meta: dict
    config: dict
    folder: str


def load_run(folder: str) -> Run:
    """The summary.json of a run folder, with a readable label (a clear error if it is missing), and its
    config.json ({} without one: a summary.json copied on its own still compares side by side)."""
    path = os.path.join(folder, "summary.json")
    if not os.path.isfile(path):
        raise RunFolderError(f"{path} not found: run the benchmark (or --report-only) there first")
    has_config = os.path.isfile(os.path.join(folder, CONFIG_NAME))
    config = RunStore.open_readonly(folder).config if has_config else {}
    with open(path) as f:
        meta = json.load(f)
    try:
        summary = Summary.from_json(meta)
    except ValueError as err:
        raise RunFolderError(f"{path}: {err} (`python -m bench RUN --out {folder} --report-only`)") from None
    cells = [n for by_m in summary.counts.values() for n in by_m.values()]
    episodes = f"{min(cells)}-{max(cells)}" if cells and min(cells) != max(cells) else (str(cells[0]) if cells else "0")
    label = (f"`{meta['world_model']}`, replan every {meta.get('replan_every', '?')}"
             f" ({meta.get('profile', '?')}, {episodes} ep.)")
    return Run(label, summary, meta, config, folder)


def world_name(run: Run) -> str:
    return str(run.config.get("world", {}).get("name", "?"))


def _splits(summary: Summary) -> list[tuple[str, str]]:
    """(label, key) of the training axis, each OOD axis and the OOD average present in a run."""
    return [(split_label(k), k) for k in summary.split_keys()]


def _value(est: Estimate | None, decimals: int) -> str:
    return MISSING if not est else f"{est.value:.{decimals}f}"


def values_table(runs: Sequence[Run], splits: Sequence[str] | None = None) -> str:
    methods = list(dict.fromkeys(m for r in runs for m in r.summary.methods))
    rows = []
    for r in runs:
        s = r.summary
        for j, (label, key) in enumerate(_splits(s)):
            if splits and key not in splits:
                continue
            block = s.values(key)
            cells = []
            for m in methods:
                e = block.get(m) or {}
                cells.append(" / ".join([_value(e.get("success_once"), 3), _value(e.get("success_at_end"), 3),
                                         _value(e.get("actions"), 1)]))
            rows.append([r.label if j == 0 else "", label, *cells])
        cost = []
        for m in methods:
            lat = (s.ood_average.get(m) or {}).get("latency") or next(
                ((s.axes[a].get(m) or {}).get("latency") for a in s.axes), None)
            plans = r.meta.get("diagnostics", {}).get(m, {}).get("plans per episode")
            cost.append((MISSING if not lat else f"{lat.value:.2f}x")
                        + ("" if plans is None else f", {plans:.3g} plans"))
        rows.append(["", "cost: latency, plans/episode", *cost])
    return "\n".join(markdown_table(["Run", "Split", *map(method_label, methods)], rows)) + "\n"


def differences_table(runs: Sequence[Run], splits: Sequence[str] | None = None) -> str:
    methods = list(dict.fromkeys(m for r in runs for m in r.summary.methods if m != r.summary.baseline))
    base = method_label(runs[0].summary.baseline or "baseline")
    rows = []
    for r in runs:
        first = True
        for label, key in _splits(r.summary):
            if splits and key not in splits:
                continue
            block = r.summary.paired(key)
            for j, metric in enumerate(SPLIT_METRICS):
                cells = [format_difference(metric, (block.get(m) or {}).get(metric)) for m in methods]
                rows.append([r.label if first else "", label if j == 0 else "", METRIC_LABELS[metric], *cells])
                first = False
    header = ["Run", "Split", "Metric", *(f"{method_label(m)} - {base}" for m in methods)]
    return "\n".join(markdown_table(header, rows)) + "\n"


def settings_table(summary: Summary, label: str, metric: str = "success_once",
                   splits: Sequence[str] | None = None) -> str:
    """One row per setting of a run's ``summary`` (titled with its ``label``): each method's ``metric`` and
    the paired differences to the baseline with their intervals (the per-setting view of Tables A3-A5);
    with ``splits``, the settings of the axes named there (``ood_average``: of every OOD axis)."""
    base = summary.baseline or "baseline"
    others = [m for m in summary.methods if m != base]
    decimals = 1 if metric == "actions" else 3
    diffs = (summary.differences or {}).get("settings", {})
    shown = {setting for split in (splits or summary.split_keys()) for setting in summary.split_settings(split)}
    rows = [[setting_label(setting),
             *(_value((summary.settings[setting].get(m) or {}).get(metric), decimals) for m in summary.methods),
             *(format_difference(metric, (diffs.get(setting, {}).get(m) or {}).get(metric)) for m in others)]
            for settings in summary.axis_settings.values() for setting in settings if setting in shown]
    header = ["Setting", *map(method_label, summary.methods),
              *(f"{method_label(m)} - {method_label(base)}" for m in others)]
    return "\n".join([f"{METRIC_LABELS[metric]} per setting, {label}", ""] + markdown_table(header, rows)) + "\n"


def check_splits(runs: Sequence[Run], splits: Sequence[str] | None) -> None:
    """RunFolderError naming a ``--splits`` name that is a split of none of ``runs`` (it printed empty tables)."""
    known = dict.fromkeys(k for r in runs for k in r.summary.split_keys())
    unknown = [s for s in splits or () if s not in known]
    if unknown:
        raise RunFolderError(f"--splits: {unknown[0]!r} is a split of none of the runs (they have {', '.join(known)})")


def compare_markdown(runs: Sequence[Run], splits: Sequence[str] | None = None,
                     per_setting: str | None = None) -> str:
    check_splits(runs, splits)
    if len({world_name(r) for r in runs}) > 1:  # runs of several worlds side by side: each label names its world
        runs = [r._replace(label=f"{world_name(r)}: {r.label}") for r in runs]
    if len({r.label for r in runs}) < len(runs):  # runs the label cannot tell apart (another seed, alpha, policy, ...)
        runs = [r._replace(label=f"{r.label}, {r.folder}") for r in runs]
    detail = ("".join("\n" + settings_table(r.summary, r.label, per_setting, splits) for r in runs)
              if per_setting else "")
    return ("### Values: Success@once / Success@end / Actions (lower is better) per split\n\n"
            + values_table(runs, splits)
            + "\n### Paired differences to the baseline, 95% paired bootstrap intervals (**bold**: excludes 0)\n\n"
            + differences_table(runs, splits) + detail)


def across_markdown(folders: Sequence[str], method: str, splits: Sequence[str] | None = None,
                    num_resamples: int = 2000, per_setting: str | None = None) -> str:
    """The table of ``--across``: ``method`` of each later run minus the first run's, paired by
    (setting, episode), per split (see the module docstring); with ``per_setting`` (a metric), also a row
    per paired setting: ``method``'s value in each run and each later run's paired difference."""
    runs = [load_run(f) for f in folders]
    check_splits(runs, splits)
    for what, values in (("seeds", {r.config.get("seed") for r in runs}), ("worlds", {world_name(r) for r in runs})):
        if len(values) > 1:
            raise RunFolderError(f"--across: the runs' {what} differ ({', '.join(sorted(map(str, values)))}): their "
                                 "episodes are not the same ones")
    labels = [f"run {i}" for i in range(len(runs))]
    axes = {a: list(ss) for a, ss in runs[0].summary.axis_settings.items()}
    cells = {}
    for label, folder in zip(labels, folders):
        store = RunStore.open_readonly(folder)
        for ss in axes.values():
            for setting in ss:
                records = store.load(folder_setting(setting), method)
                if records:
                    cells[(setting, label)] = episode_arrays(records)
    if not any(k[1] == labels[0] for k in cells):
        raise RunFolderError(f"--across: {folders[0]} has no episodes of method {method!r}")
    fewer = {}  # a run that holds fewer episodes of a setting (a shorter or unfinished run): the shared ones
    for setting in {s for s, _ in cells}:
        held = [cells[(setting, lab)]["episode"] for lab in labels if (setting, lab) in cells]
        common = functools.reduce(np.intersect1d, held)
        if len(held) == len(labels) and any(e.size != common.size for e in held):
            fewer[setting] = (common.size, max(e.size for e in held))
            for lab in labels:
                keep = np.isin(cells[(setting, lab)]["episode"], common)
                cells[(setting, lab)] = {k: v[keep] for k, v in cells[(setting, lab)].items()}
    shared = {a: [s for s in ss if all((s, lab) in cells and cells[(s, lab)]["episode"].size for lab in labels)]
              for a, ss in axes.items()}
    restricted = shared != axes  # pairs exist only where every run holds the setting
    axes = {a: ss for a, ss in shared.items() if ss}
    if not axes:
        raise RunFolderError(f"--across: no setting has episodes of {method!r} in every run")
    seed = runs[0].config.get("seed", 0)
    summary = summarize(cells, axes, labels, baseline=labels[0], num_resamples=num_resamples, seed=seed)
    lines = [f"{method_label(method)} across runs, paired by episode (run i - run 0; **bold**: excludes 0):", ""]
    lines += [f"- run {i}: {folder} ({r.label})" for i, (folder, r) in enumerate(zip(folders, runs))]
    if restricted:
        lines.append(f"- paired over the settings every run holds: {', '.join(s for ss in axes.values() for s in ss)}")
    if fewer:
        counts = [f"{s} {fewer[s][0]} of {fewer[s][1]}" for ss in axes.values() for s in ss if s in fewer]
        lines.append(f"- paired over the episodes every run holds: {', '.join(counts)}")
    rows = []
    for label, key in _splits(runs[0].summary):  # the first run's splits, in its report's order
        if (splits and key not in splits) or (key not in axes and key != OOD_AVERAGE):
            continue
        block = summary.paired(key)
        rows += [[label if j == 0 else "", METRIC_LABELS[metric],
                  *(format_difference(metric, (block.get(lab) or {}).get(metric)) for lab in labels[1:])]
                 for j, metric in enumerate(SPLIT_METRICS)]
    header = ["Split", "Metric", *(f"run {i} - run 0" for i in range(1, len(runs)))]
    markdown = "\n".join(lines + [""] + markdown_table(header, rows)) + "\n"
    if per_setting:
        markdown += "\n" + settings_table(summary, f"{method_label(method)} across runs", per_setting, splits)
    return markdown


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folders", nargs="+", metavar="DIR", help="run folders (each with a summary.json)")
    parser.add_argument("--splits", nargs="+", action="extend", default=None, metavar="S",
                        help="only these splits: axis names (training, vision, ...) and/or ood_average")
    parser.add_argument("--per-setting", default=None, choices=SPLIT_METRICS, metavar="METRIC",
                        help="also one table per run with a row per setting for METRIC "
                             f"({', '.join(SPLIT_METRICS)}) and the paired differences to the baseline "
                             "(with --across: one table, METHOD's METRIC per setting in each run and the "
                             "paired differences to the first run); with --splits, the settings of those axes")
    parser.add_argument("--across", default=None, metavar="METHOD",
                        help="instead: METHOD of each later run minus the first run's, paired by episode (the runs "
                             "must share seed and episodes)")
    parser.add_argument("--out", type=writable_file, default=None, metavar="FILE",
                        help="also write the markdown to FILE")
    parser.set_defaults(_parser=parser)


def main(args: argparse.Namespace) -> int:
    if args.across:
        if len(args.folders) < 2:
            args._parser.error("argument --across: give at least two run folders")
        markdown = across_markdown(args.folders, args.across, args.splits, per_setting=args.per_setting)
    else:
        markdown = compare_markdown([load_run(f) for f in args.folders], args.splits, args.per_setting)
    print(markdown)
    if args.out:
        write_text_atomic(args.out, markdown)
        print(f"bench compare: written to {args.out}", file=sys.stderr)
    return 0
