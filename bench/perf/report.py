"""The markdown report and PNG plots of ``python -m bench perf`` from its results dict (perf.json).

``write_report(results, out_dir)`` writes ``report.md`` plus ``limit.png``, ``scaling.png``,
``resampling.png`` and ``appendix_i.png`` (each only when its section ran). Sections that failed
are reported with their error; sections that did not run are left out.
"""
from __future__ import annotations

from pathlib import Path

from bench.plot import save_figure
from bench.tables import markdown_row, markdown_table

GOAL_LIMIT = 1.05
GOAL_SPEEDUP = 10.0
GOAL_COMPILE_S = 5.0


def _ms(summary: dict) -> str:
    return f"{summary['median_s'] * 1e3:.1f}"


def _ok(flag: bool) -> str:
    return "met" if flag else "NOT met"


def _limit_md(r: dict) -> list[str]:
    lines = [f"## 1. The propagation limit (N={r['num_particles']}, P={r['horizon']})", "",
             "`limit` = the N x P propagations alone: a jitted scan of `psmc.smc.propose_chunk` (policy forwards, "
             "psmc's inverse-CDF sampler at the chunk's exponent, world steps), tokens and states kept "
             "(bench/perf/limit.py). Ratios are medians of per-round ratios. Ladder, every rung psmc's own code: "
             "`ladder_log_q` = limit + log q and log q_beta consumed; `ladder_weights` = `psmc.smc.run_chunks` "
             "(the scan of `psmc.smc.step`) never resampling: + weights, ramp reweighting, ESS, evidence; "
             "`ladder_resampling` = `run_chunks` as configured: + systematic resampling; `psmc` = "
             "`psmc.power_smc`: + the genealogy.", ""]
    for pname, pr in r["policies"].items():
        t_lim = pr["times"]["limit"]["median_s"]
        lines += [f"**policy: {pname}** (load average {pr['load_average']:.1f})", ""] + markdown_table(
            ("program", "median ms", "/ limit", "extra ms per chunk over limit"),
            [(name, _ms(s), f"{pr['ratio_to_limit'][name]:.3f}", f"{(s['median_s'] - t_lim) / r['horizon'] * 1e3:+.2f}")
             for name, s in pr["times"].items()])
        ratio = pr["ratio_to_limit"]["psmc"]
        lines += ["", f"psmc / limit = **{ratio:.3f}** (goal <= {GOAL_LIMIT}: {_ok(ratio <= GOAL_LIMIT)})", ""]
    comp = r.get("compile", {})
    if comp:
        lines += markdown_table(("program", "trace s", "lower s", "XLA compile s", "XLA temp MiB"),
                                [(name, f"{c['trace_s']:.2f}", f"{c['lower_s']:.2f}", f"{c['compile_s']:.2f}",
                                  f"{c.get('memory', {}).get('temp_size_in_bytes', 0) / 2**20:.1f}")
                                 for name, c in comp.items()]) + [""]
    return lines


def _compile_md(r: dict) -> list[str]:
    lines = ["## 3b. Compile time and no-retrace proof", "",
             f"First call of `jax.jit(psmc.power_smc)` (Table A1 configuration, N={r['num_particles']}; trace + "
             f"compile + one run): **{r['first_call_compile_and_run_s']:.1f} s** (goal < {GOAL_COMPILE_S} s: "
             f"{_ok(r['first_call_compile_and_run_s'] < GOAL_COMPILE_S)}; load average {r['load_average']:.1f}).", ""]
    lines += markdown_table(("later call", "new traces", "seconds"),
                            [(c["call"], c["new_traces"], f"{c['seconds']:.3f}") for c in r["calls"]])
    lines += ["", f"Total traces over {1 + len(r['calls'])} calls: **{r['total_traces']}**; jit cache entries: "
              f"{r['jit_cache_size']}.", ""]
    if r["component_compile_s"]:
        lines += ["Compile time of the components alone (s):", ""]
    return lines + [f"- {k}: {v:.2f}" for k, v in r["component_compile_s"].items()] + [""]


def _others_md(r: dict) -> list[str]:
    lines = [f"## 2. Against other implementations (N={r['num_particles']}, P={r['horizon']}, alpha={r['alpha']:g}, "
             "Table A1 schedule, same weights and world)", ""]
    lines += markdown_table(("implementation", "median ms", "psmc speed-up"),
                            [("psmc (jax.jit)", _ms(r["times"]["psmc"]), 1)])
    names = {"torch_eager": f"eager PyTorch {r['torch_version']} ({r['torch_threads']} threads), bench/perf/torch_reference.py",
             "particles": f"particles {r['particles_version']} FeynmanKac + jitted JAX chunk step, bench/perf/particles.py",
             "particles_torch_step": f"particles {r['particles_version']} FeynmanKac + eager torch chunk step"}
    for k, label in names.items():
        if k in r["speedup_of_psmc"]:
            sp = r["speedup_of_psmc"][k]
            lines.append(markdown_row((label, _ms(r["times"][k]), f"**{sp:.1f}x** ({_ok(sp >= GOAL_SPEEDUP)})")))
    return lines + ["", f"(load average {r['load_average']:.1f})", ""]


def _resampling_md(r: dict) -> list[str]:
    times = ("psmc_from_log_weights", "blackjax_from_weights", "blackjax_from_log_weights")
    lines = [f"## 2c. Systematic resampling: psmc vs BlackJAX {r['blackjax_version']}", ""] + markdown_table(
        ("N", "psmc (log weights) ms", "blackjax (weights) ms", "blackjax (log weights, + softmax) ms",
         "psmc / blackjax", "psmc / blackjax (+softmax)"),
        [(row["num_particles"], *(f"{row['times'][k]['median_s'] * 1e3:.3f}" for k in times),
          f"{row['psmc_over_blackjax']:.2f}", f"{row['psmc_over_blackjax_from_log_weights']:.2f}")
         for row in r["rows"]])
    return lines + ["", "psmc takes unnormalised log weights (and handles NaN / -inf / float32 cumsum ends); "
                    "BlackJAX takes normalised weights. Ratio < 1: psmc faster.", ""]


def _scaling_md(r: dict) -> list[str]:
    mib = lambda row, k: f"{row.get('memory', {}).get(k, 0) / 2**20:.1f}"  # noqa: E731
    lines = ["## 3. Scaling of psmc.power_smc", ""] + markdown_table(
        ("N", "P", "median ms", "us per particle-chunk", "compile s", "XLA temp MiB", "XLA args+out+temp MiB"),
        [(row["num_particles"], row["horizon"], f"{row['median_s'] * 1e3:.1f}" + ("*" if row.get("single_call") else ""),
          f"{row['per_particle_chunk_us']:.1f}", f"{row['compile_s']:.1f}", mib(row, "temp_size_in_bytes"),
          mib(row, "peak_estimate_bytes")) for row in r["rows"]])
    return lines + ["", "\\* a single call (the first after compilation): the configuration is too slow to repeat "
                    "within the profile's budget. Compile 0.0: served from the in-process cache (same shapes "
                    "compiled by an earlier section).", "",
                    f"Peak RSS of the whole perf process: {r['peak_rss_bytes'] / 2**20:.0f} MiB.", ""]


def _appendix_md(r: dict) -> list[str]:
    m, p = r["measured_over_baseline"], r["predicted_over_baseline"]
    return [f"## 4. Appendix I measured (P={r['horizon']}, B={r['block_size']}, M={r['mh_moves']}, "
            f"N={r['num_particles']})", "", *markdown_table(
                ("planner", "median ms", "measured / baseline", "predicted / baseline"),
                [("baseline (T=0.6)", _ms(r["times"]["baseline"]), 1, 1),
                 ("MH", _ms(r["times"]["mh"]), f"{m['mh']:.1f}", f"{p['mh_paper']:.1f} = 1 + M(G+1)/4 "
                  f"(this implementation's expectation: {p['mh_this_implementation']:.1f})"),
                 ("Power-SMC", _ms(r["times"]["psmc"]), f"{m['psmc']:.2f}", f"{p['psmc']:.2f} = N / s_eff(N)")]), "",
            f"s_eff({r['num_particles']}) measured on this CPU = N tau(1) / tau(N) = **{r['s_eff']:.1f}** "
            f"(tau(b): the propagation limit at batch b). MH acceptance rate {r['mh_acceptance_rate']:.2f}. "
            f"The Power-SMC/MH wall-clock ratio is {m['psmc'] / m['mh']:.3f}.", ""]


def _bridge_md(title: str, r: dict) -> list[str]:
    """A simulator bridge's section: its scalar quantities in one table (or why it was not measured)."""
    lines = [title, ""]
    if not r.get("available"):
        return lines + [f"Not measured: {r.get('reason', 'unavailable')}.", ""]
    keys = [k for k in r if k not in ("available", "section_seconds") and not isinstance(r[k], (dict, list))]
    return lines + markdown_table(("quantity", "value"),
                                  [(k, f"{r[k]:.3f}" if isinstance(r[k], float) else r[k]) for k in keys]) + [""]


def _torch_bridge_md(r: dict) -> list[str]:
    t = r["times"]
    rows = [("jax_logits", "JAX head: jit(vmap(logits)) of N observations"),
            ("bridge_logits", "torch port through the bridge: jit(vmap(logits)), one pure_callback"),
            ("torch_forward", "the torch module alone (eager, inference_mode, no JAX)"),
            ("psmc_jax", f"jit(psmc.power_smc), JAX head (P={r['horizon']})"),
            ("psmc_bridge", f"jit(psmc.power_smc), torch head through the bridge (P={r['horizon']})"),
            ("tiny_openvla", "tiny OpenVLA-OFT stand-in (2-layer Llama) through the bridge, 56 x 256 logits")]
    lines = [f"## 6. Torch policy bridge (N={r['num_particles']}, toy world, same weights)", ""] + markdown_table(
        ("program", "median ms", "min ms"),
        [(label, f"{t[k]['median_s'] * 1e3:.3f}", f"{t[k]['min_s'] * 1e3:.3f}") for k, label in rows if k in t])
    min_overhead = (t["psmc_bridge"]["min_s"] - t["psmc_jax"]["min_s"]) / r["horizon"] * 1e3
    calls = r["torch_calls_per_plan"]
    one_call = calls == [r["num_particles"]] * r["horizon"]
    lines += ["", f"Bridge overhead inside Power-SMC: **{r['bridge_overhead_per_chunk_ms']:+.2f} ms per chunk** "
              f"(medians; from the minima {min_overhead:+.2f} ms; psmc_bridge / psmc_jax = {r['psmc_bridge_over_jax']:.2f}, "
              f"median of per-round ratios); crossing cost (bridge_logits - "
              f"torch_forward): {r['crossing_ms']:+.3f} ms per call. Torch calls per plan: {len(calls)} of batch "
              f"{sorted(set(calls))} ({'one per chunk for all particles' if one_call else 'NOT one per chunk'}); "
              f"same plan as the JAX head for the same key: {r['same_plan_as_jax']}; max |logit difference| / "
              f"max |logit|: {r['max_logit_difference_relative']:.1e}. torch {r['torch_version']}, "
              f"{r['torch_threads']} threads, load average {r['load_average']:.1f}.", ""]
    return lines


def _plot_all(results: dict, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    lim = results.get("limit")
    if lim and "policies" in lim:
        fig, ax = plt.subplots(figsize=(8, 4))
        pnames = list(lim["policies"])
        progs = list(lim["policies"][pnames[0]]["times"])
        width = 0.8 / len(pnames)
        for i, pname in enumerate(pnames):
            vals = [lim["policies"][pname]["times"][k]["median_s"] * 1e3 for k in progs]
            ax.bar([j + i * width for j in range(len(progs))], vals, width, label=pname)
        ax.set_xticks([j + 0.4 - width / 2 for j in range(len(progs))], progs, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel("ms per plan (median)")
        ax.set_title(f"Power-SMC vs propagation limit, N={lim['num_particles']}, P={lim['horizon']}")
        ax.legend()
        written.append(_saved(fig, out_dir, "limit.png"))
    sc = results.get("scaling")
    if sc and "rows" in sc:
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        rows = sc["rows"]
        by_n = sorted({r["horizon"] for r in rows}, key=lambda p: -sum(r["horizon"] == p for r in rows))[0]
        rn = sorted([r for r in rows if r["horizon"] == by_n], key=lambda r: r["num_particles"])
        by_p = sorted({r["num_particles"] for r in rows}, key=lambda n: -sum(r["num_particles"] == n for r in rows))[0]
        rp = sorted([r for r in rows if r["num_particles"] == by_p], key=lambda r: r["horizon"])
        axes[0].loglog([r["num_particles"] for r in rn], [r["median_s"] * 1e3 for r in rn], "o-")
        axes[0].set_xlabel(f"N (P={by_n})")
        axes[0].set_ylabel("ms per plan")
        axes[1].plot([r["horizon"] for r in rp], [r["median_s"] * 1e3 for r in rp], "o-")
        axes[1].set_xlabel(f"P (N={by_p})")
        axes[2].loglog([r["num_particles"] for r in rn], [r["memory"].get("temp_size_in_bytes", 1) / 2**20 for r in rn],
                       "o-")
        axes[2].set_xlabel(f"N (P={by_n})")
        axes[2].set_ylabel("XLA temp MiB")
        fig.suptitle("psmc.power_smc scaling")
        written.append(_saved(fig, out_dir, "scaling.png"))
    rs = results.get("resampling")
    if rs and "rows" in rs:
        fig, ax = plt.subplots(figsize=(6, 4))
        ns = [r["num_particles"] for r in rs["rows"]]
        for key, label in (("psmc_from_log_weights", "psmc (log weights)"),
                           ("blackjax_from_weights", "blackjax (weights)"),
                           ("blackjax_from_log_weights", "blackjax (+ softmax)")):
            ax.loglog(ns, [r["times"][key]["median_s"] * 1e3 for r in rs["rows"]], "o-", label=label)
        ax.set_xlabel("N")
        ax.set_ylabel("ms")
        ax.set_title("systematic resampling")
        ax.legend()
        written.append(_saved(fig, out_dir, "resampling.png"))
    ap = results.get("appendix_i")
    if ap and "measured_over_baseline" in ap:
        fig, ax = plt.subplots(figsize=(5, 4))
        m, p = ap["measured_over_baseline"], ap["predicted_over_baseline"]
        ax.bar([0, 1], [m["mh"], m["psmc"]], 0.35, label="measured")
        ax.bar([0.35, 1.35], [p["mh_paper"], p["psmc"]], 0.35, label="predicted (Appendix I)")
        ax.set_xticks([0.175, 1.175], ["MH", "Power-SMC"])
        ax.set_ylabel("planner time / baseline")
        ax.legend()
        written.append(_saved(fig, out_dir, "appendix_i.png"))
    return written


def _saved(fig, out_dir: Path, name: str) -> str:
    """Writes ``fig`` to out_dir/name (bench.plot.save_figure: atomically, then closed); returns ``name``."""
    save_figure(fig, str(out_dir / name), "", dpi=110)
    return name


def write_report(results: dict, out_dir: Path) -> Path:
    """Writes report.md and the plots into out_dir; returns the report's path."""
    out_dir = Path(out_dir)
    meta = results["meta"]
    shared = max(meta.get("load_average_start", 0.0), meta.get("load_average_end", 0.0)) > 1.5
    lines = ["# psmc performance report (`python -m bench perf`)", "",
             f"- date: {meta['date']}; machine: {meta['cpu_count']}-core {meta['machine']} CPU"
             f"{' (' + meta['cpu_model'] + ')' if meta.get('cpu_model') else ''}"
             f"{', no GPU' if all('cpu' in d.lower() for d in meta['devices']) else ''}"
             f"{', shared with other processes' if shared else ''} (1-min load average {meta.get('load_average_start', 0):.1f} "
             f"at start, {meta.get('load_average_end', 0):.1f} at end); jax {meta['jax']}, devices {meta['devices']}",
             f"- command: `{meta['command']}`; profile `{meta['profile']['name']}`; policy: {meta['policy_source']}",
             (f"- resumed (`--resume`): sections {', '.join(meta['resumed_sections'])} were kept from the run "
              "that wrote perf.json first" if meta.get("resumed_sections") else "- one uninterrupted run"),
             f"- total run time {meta.get('elapsed_s', 0):.0f} s (this invocation). All times warm, compile excluded, block_until_ready, "
             "medians of interleaved repetitions.", ""]
    writers = {"limit": _limit_md, "others": _others_md, "resampling": _resampling_md, "scaling": _scaling_md,
               "compile": _compile_md, "appendix_i": _appendix_md,
               "maniskill": lambda r: _bridge_md("## 5. ManiSkill bridge", r), "torch_bridge": _torch_bridge_md,
               "metaworld": lambda r: _bridge_md("## 7. Meta-World bridge (MuJoCo)", r)}  # in the report's order
    for name, writer in writers.items():
        r = results.get(name)
        if r is None:
            continue
        if "error" in r:
            lines += [f"## {name}: FAILED", "", "```", r["error"], "```", ""]
        else:
            try:
                lines += writer(r)
            except (KeyError, TypeError, ZeroDivisionError) as err:
                lines += [f"## {name}: could not be rendered ({type(err).__name__}: {err})", ""]
    try:
        plots = _plot_all(results, out_dir)
    except Exception as err:  # noqa: BLE001 - a plotting problem must not lose the report
        plots = []
        lines += [f"(plots failed: {type(err).__name__}: {err})", ""]
    if plots:
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
