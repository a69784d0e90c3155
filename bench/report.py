"""The report of a closed-loop run: results.md (the header paragraph, Tables A2-A5, the paired
differences, planner diagnostics, the execution section of batched runs), summary.json
(``bench.summary.Summary.to_json`` plus the run's world model, diagnostics and timing) and summary.png,
built from a run folder's episodes (``run_report``: the markdown with the Summary and the episodes it read, which
the sweep's and Meta-World's reports reuse; ``build_report``: the markdown alone)."""
from __future__ import annotations

import contextlib
import os
import platform
from typing import Any, Mapping, NamedTuple, Sequence

import jax

from bench.metrics import CONVENTIONS, episode_arrays
from bench.plot import plot_summary
from bench.store import RunStore, write_json_atomic, write_text_atomic
from bench.summary import summarize
from bench.tables import MISSING, format_or_missing, markdown_table, report_markdown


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


def cpu_model() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo; else what ``platform`` knows; "" when neither says)."""
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    return platform.processor()


def machine_line() -> str:
    """This process's machine, as sessions.jsonl records it for the process that runs a run's episodes (the CPU
    model too: XLA's float rounding can differ between CPUs, docs/testing.md)."""
    model = cpu_model()
    return (f"{os.cpu_count()}-core {platform.machine()} {platform.system()}{f' ({model})' if model else ''}, "
            f"jax {jax.__version__} on {jax.default_backend()}")


def machines_line(store: RunStore, session_ids: set) -> str:
    """The report's Machine line: the machines and days of the processes that ran the reported episodes (from
    sessions.jsonl), not of the process that builds the report (a --report-only elsewhere, later)."""
    ran = [s for s in store.sessions() if s.get("session") in session_ids]
    machines = dict.fromkeys(s.get("machine", "not recorded")
                             + (" (the Ray driver; the episodes ran on its cluster's workers)"
                                if s.get("execution", {}).get("executor") == "ray" else "") for s in ran)
    days = sorted({str(s.get("started", ""))[:10] for s in ran} - {""})
    if not machines:
        return "not recorded (no sessions.jsonl line for these episodes)"
    return "; ".join(machines) + (f" ({days[0]}" + (f" to {days[-1]}" if len(days) > 1 else "") + ")" if days else "")


WORLD_MODEL_TEXT = {
    "clone": "the environment itself, state and random stream copied: an executed plan unfolds as imagined",
    "resampled": "the same simulator, its random draws redrawn from the planner's keys",
    "learned": "a dynamics model learned from logged transitions, executed in the true environment",
}


def report_header(config: Mapping, methods: Sequence[str], num_resamples: int, sessions: int,
                  horizon: int | None, chunk_len: int | None, machines: str) -> str:
    """The paragraph printed above every table: scale, protocol, intervals, conventions, machine."""
    methods = [m for m in methods if m in config.get("methods", {})]
    replan = config["replan_every"]
    horizon_text = f"{horizon} low-level steps" if horizon else "the world's horizon"
    chunk_text = f" ({-(-horizon // chunk_len)} chunks of {chunk_len})" if horizon and chunk_len else ""
    planners = [m for m in methods if config["methods"][m]["kind"] != "decode"]
    decoders = [m for m in methods if config["methods"][m]["kind"] == "decode"]
    world_model = config["world_model"]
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
        f"**Machine** that ran the episodes: {machines}.",
    ]
    return "\n".join(lines)


class RunReport(NamedTuple):
    """What ``run_report`` wrote and what it was built from."""

    markdown: str  # results.md
    summary: Any  # bench.summary.Summary of the selection (baseline "baseline")
    cells: dict  # (setting, method) -> bench.metrics.episode_arrays of its episodes
    records: dict  # method -> its episode records over the settings
    summary_json: dict  # what summary.json holds
    machines: str  # the machines and days of the processes that ran these episodes (``machines_line``)


def build_report(exp, store: RunStore, num_resamples: int = 2000, make_plot: bool = True,
                 level: float = 0.95) -> str:
    """``run_report``'s markdown."""
    return run_report(exp, store, num_resamples, make_plot, level).markdown


def run_report(exp, store: RunStore, num_resamples: int = 2000, make_plot: bool = True,
               level: float = 0.95) -> RunReport:
    """Reads the selection's episodes from ``store`` and writes DIR/results.md, DIR/summary.json and
    DIR/summary.png."""
    cells = {}
    horizon = None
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
    summary = summarize(cells, exp.selected_axes(), exp.methods, baseline="baseline", num_resamples=num_resamples,
                        level=level, seed=exp.seed)

    timing = timing_summary(by_method)  # serial latency subset vs batched episodes (below)
    machines = machines_line(store, sessions)
    header = report_header(store.config, exp.methods, num_resamples, len(sessions), horizon, chunk_len, machines)
    if latency_note(timing):
        header += "\n" + latency_note(timing)
    world_model = store.config["world_model"]
    markdown = report_markdown(summary, header, title=f"Closed-loop benchmark: {exp.run} ({exp.profile.name}, "
                                                      f"world model {world_model})")
    markdown += "\n" + diagnostics_markdown(diagnostics)
    if timing_markdown(timing):
        markdown += "\n" + timing_markdown(timing)
    out = store.out_dir
    write_text_atomic(os.path.join(out, "results.md"), markdown)
    summary_json = {**summary_to_json(summary, world_model),
                    "diagnostics": {m: {k: sum(v) / len(v) for k, v in by_key.items()}
                                    for m, by_key in diagnostics.items()},
                    "replan_every": store.config.get("replan_every"), "profile": store.config.get("profile"),
                    "timing": timing}
    write_json_atomic(os.path.join(out, "summary.json"), summary_json)
    if make_plot and cells:
        plot_summary(summary, os.path.join(out, "summary.png"),
                     title=f"{exp.run} / {exp.profile.name}: 95% bootstrap intervals")
    return RunReport(markdown, summary, cells, by_method, summary_json, machines)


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


def episode_seconds(record: Mapping) -> float | None:
    """An episode's seconds: a batched one's share of its batch's wall clock (the batch shared evenly
    among the episodes it computed), else its own wall clock (None when it has neither)."""
    if record.get("batch"):
        return float(record["batch"]["wall_s"]) / int(record["batch"]["episodes"])
    return None if record.get("wall_s") is None else float(record["wall_s"])


def timing_summary(records_by_method: Mapping[str, Sequence[Mapping]]) -> dict:
    """method -> serial and batched episode counts and seconds per episode (None when absent).

    Serial: mean of the episodes' own wall clocks (latency). Batched: each batch's wall clock shared
    evenly among the episodes it computed (throughput); ``speedup`` = serial / batched seconds per episode.
    """
    out = {}
    for m, records in records_by_method.items():
        serial = [float(r["wall_s"]) for r in records if r.get("wall_s") is not None]
        shares = [episode_seconds(r) for r in records if r.get("batch")]
        row = {"serial_episodes": len(serial), "serial_s": sum(serial) / len(serial) if serial else None,
               "batched_episodes": len(shares), "batched_s": sum(shares) / len(shares) if shares else None,
               "batch_sizes": sorted({int(r["batch"]["size"]) for r in records if r.get("batch")}),
               "batch_modes": sorted({r["batch"]["mode"] for r in records if r.get("batch")})}
        row["speedup"] = (row["serial_s"] / row["batched_s"]) if serial and shares else None
        out[m] = row
    return out


def latency_note(timing: Mapping[str, Mapping]) -> str | None:
    """The sentence the table header needs when some episodes ran batched (None otherwise)."""
    if not any(t["batched_episodes"] for t in timing.values()):
        return None
    serial = sorted({t["serial_episodes"] for t in timing.values()})
    return ("Latency comes from the serially run episodes only (" + "/".join(map(str, serial)) + " per method over "
            "the report's settings; the latency subset); the other episodes ran in batches (bench.batched) and "
            "have no wall clock of their own: see Execution below for their throughput.")


def timing_markdown(timing: Mapping[str, Mapping]) -> str:
    """The "Execution" section of a report with batched episodes (empty string otherwise)."""
    if not any(t["batched_episodes"] for t in timing.values()):
        return ""
    lines = ["### Execution: serial latency subset vs batched episodes", "",
             "Seconds per episode: serial = mean wall clock of a serially run episode (reset, plans, chunks, host "
             "transfers); batched = a batch's wall clock divided by the episodes it ran (compilation excluded). "
             "Measured in the processes that ran them (see sessions.jsonl for hosts and load).", ""]
    lines += markdown_table(
        ("Method", "serial episodes", "s / episode (serial)", "batched episodes", "batch size, mode",
         "s / episode (batched)", "speed-up"),
        [(m, t["serial_episodes"], format_or_missing(t["serial_s"], "{:.4f}"), t["batched_episodes"],
          f"{','.join(map(str, t['batch_sizes'])) or MISSING} {','.join(t['batch_modes'])}",
          format_or_missing(t["batched_s"], "{:.4f}"), format_or_missing(t["speedup"], "{:.1f}x"))
         for m, t in timing.items()])
    return "\n".join(lines) + "\n"
