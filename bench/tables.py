"""Markdown tables in the layout of paper.md Table A2 (axis summary) and Tables A3-A5 (per setting).

Each table is preceded by the run's header (scale of the profile, protocol, metric conventions,
interval method) so a table copied on its own still says what it measured. Cells read
``value [low, high]`` with the 95% bootstrap interval; the best value of each row is bold (ties
included, compared at the printed precision), higher-is-better for success, lower for Actions and
Latency, as in the paper.
"""
from __future__ import annotations

from typing import Sequence

from bench.bootstrap import Estimate
from bench.metrics import HIGHER_IS_BETTER, METRIC_LABELS, METRICS
from bench.names import TRAINING_AXIS, axis_label, axis_short_label, method_label, setting_label
from bench.summary import DIFFERENCE_METRICS, OOD_AVERAGE, Summary, ood_axes

DECIMALS = {"success_once": 3, "success_at_end": 3, "actions": 2, "latency": 3}
MISSING = "—"


def markdown_row(cells: Sequence) -> str:
    """``| a | b |``: one row of a markdown table, each cell written with ``str``."""
    return "| " + " | ".join(map(str, cells)) + " |"


def markdown_table(header: Sequence, rows: Sequence[Sequence] = ()) -> list[str]:
    """The lines of a markdown table: the header row, the separator (one column per header cell), the rows."""
    return [markdown_row(header), "|" + "---|" * len(header)] + [markdown_row(r) for r in rows]


def format_or_missing(x, pattern: str) -> str:
    """``pattern.format(x)``, or the missing-value mark when ``x`` is None."""
    return MISSING if x is None else pattern.format(x)


def format_value(metric: str, value: float) -> str:
    return f"{value:.{DECIMALS[metric]}f}"


def format_cell(metric: str, est: Estimate | None, bold: bool = False, intervals: bool = True) -> str:
    if est is None:
        return MISSING
    text = format_value(metric, est.value)
    if bold:
        text = f"**{text}**"
    if intervals:
        text += f" [{format_value(metric, est.low)}, {format_value(metric, est.high)}]"
    return text


def _best(metric: str, row: Sequence[Estimate | None]) -> set[int]:
    printed = [(i, float(format_value(metric, e.value))) for i, e in enumerate(row) if e is not None]
    if len(printed) < 2:
        return set()
    pick = max if HIGHER_IS_BETTER[metric] else min
    target = pick(v for _, v in printed)
    return {i for i, v in printed if v == target}


def _metric_rows(split: str, by_method: dict, methods: Sequence[str], intervals: bool) -> list[str]:
    rows = []
    for j, metric in enumerate(METRICS):
        row = [by_method.get(m, {}).get(metric) for m in methods]
        best = _best(metric, row)
        cells = [format_cell(metric, e, i in best, intervals) for i, e in enumerate(row)]
        rows.append(markdown_row([split if j == 0 else "", METRIC_LABELS[metric], *cells]))
    return rows


def _table(title: str, header: str, blocks: list[tuple[str, dict]], methods: Sequence[str],
           intervals: bool) -> str:
    lines = [f"### {title}", ""]
    if header:
        lines += [header, ""]
    lines += markdown_table(["Split", "Metric", *map(method_label, methods)])
    for split, by_method in blocks:
        lines += _metric_rows(split, by_method, methods, intervals)
    return "\n".join(lines) + "\n"


def split_label(key: str, ood_label: str = "OOD average") -> str:
    """The row label of a split (``Summary.split_keys``): the axis's label, or ``ood_label``."""
    return ood_label if key == OOD_AVERAGE else axis_label(key)


def axis_summary_table(summary: Summary, header: str = "", intervals: bool = True) -> str:
    """Table A2: the training setting, each OOD axis, and the axis-balanced OOD average."""
    ood = ood_axes(summary.axis_settings)
    axes_text = f"{len(ood)} axes" if len(ood) != 1 else "1 axis"
    blocks = [(split_label(k, f"OOD average ({axes_text}, axis-balanced)"), summary.values(k))
              for k in summary.split_keys()]
    return _table("Table A2. Summary over the training setting and the OOD axes", header, blocks,
                  summary.methods, intervals)


def axis_detail_table(summary: Summary, axis: str, number: str, header: str = "",
                      intervals: bool = True) -> str:
    """Tables A3-A5: the axis average ("Vision avg.") then one block per setting of the axis."""
    blocks = [(axis_short_label(axis), summary.axes[axis])]
    blocks += [(setting_label(s), summary.settings[s]) for s in summary.axis_settings[axis]]
    title = f"Table {number}. Detailed {axis}-shift results" if axis != TRAINING_AXIS else \
        f"Table {number}. Detailed training-setting results"
    return _table(title, header, blocks, summary.methods, intervals)


def format_difference(metric: str, est: Estimate | None) -> str:
    """``+0.031 [-0.010, +0.072]``; bold when the 95% interval excludes 0 (a difference the episodes
    resolve)."""
    if est is None:
        return MISSING
    d = DECIMALS[metric]
    text = f"{est.value:+.{d}f}"
    if est.low > 0 or est.high < 0:
        text = f"**{text}**"
    return f"{text} [{est.low:+.{d}f}, {est.high:+.{d}f}]"


def differences_table(summary: Summary, header: str = "") -> str:
    """Paired differences method - baseline per split (training, each OOD axis, OOD average) with
    their 95% paired bootstrap intervals; empty when there is no baseline or nothing to compare."""
    diffs = summary.differences or {}
    methods = [m for m in summary.methods if m != summary.baseline]
    if not summary.baseline or not methods or not diffs.get("axes"):
        return ""
    blocks = [(split_label(k, "OOD average (axis-balanced)"), summary.paired(k)) for k in summary.split_keys()]
    base = method_label(summary.baseline)
    lines = ["### Paired differences to the baseline (method - baseline)", ""]
    if header:
        lines += [header, ""]
    lines += ["Same episodes (initial states and environment noise) for every method; 95% paired "
              "bootstrap intervals; **bold**: the interval excludes 0. Actions: lower is better.", ""]
    lines += markdown_table(["Split", "Metric", *(f"{method_label(m)} - {base}" for m in methods)],
                            [[split if j == 0 else "", METRIC_LABELS[metric],
                              *(format_difference(metric, by_method.get(m, {}).get(metric)) for m in methods)]
                             for split, by_method in blocks for j, metric in enumerate(DIFFERENCE_METRICS)])
    return "\n".join(lines) + "\n"


def counts_note(summary: Summary) -> str:
    """One line on how many episodes each cell holds (uniform, or the range and the short cells)."""
    counts = {(s, m): by_m.get(m, 0) for s, by_m in summary.counts.items() for m in summary.methods}
    if not counts:
        return "No episodes."
    values = list(counts.values())
    top = max(values)
    if min(values) == top:
        return f"Episodes per setting and method: {top}."
    short = [f"{s}/{m}: {n}" for (s, m), n in counts.items() if n != top]
    return (f"Episodes per setting and method vary from {min(values)} to {top} "
            f"(incomplete cells: {', '.join(short[:8])}{' ...' if len(short) > 8 else ''}).")


def report_markdown(summary: Summary, header: str, intervals: bool = True, title: str | None = None) -> str:
    """All tables: A2 first, then one detail table per axis with more than one setting or any OOD axis."""
    full_header = header + ("\n\n" if header else "") + counts_note(summary)
    detailed = [a for a, settings in summary.axis_settings.items() if a != TRAINING_AXIS or len(settings) > 1]
    parts = [f"## {title}\n" if title else "", axis_summary_table(summary, full_header, intervals),
             differences_table(summary, full_header),
             *(axis_detail_table(summary, a, f"A{i}", full_header, intervals) for i, a in enumerate(detailed, 3))]
    return "\n".join(p for p in parts if p)
