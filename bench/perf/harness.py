"""``python -m bench perf``: the planner at the propagation limit, against other implementations,
its scaling and paper.md Appendix I measured, in one run on this machine.

Sections (each written to ``perf.json`` as soon as it is done; ``report.md`` and PNG plots at the end):
  limit       psmc.power_smc against the N x P propagations alone (bench.perf.limit), BC policy and a
              random-weight MLP of the same size; a ladder of psmc's own pieces (bench.perf.limit)
  compile     cold compile time of the Table A1 configuration, split trace / lower / XLA compile, and
              the proof that new policy weights or a new alpha do not retrace (trace counter)
  others      eager PyTorch Algorithm A1 (bench.perf.torch_reference) and the ``particles`` library
              (bench.perf.particles), same weights, world, N, P, alpha, schedule
  resampling  psmc.systematic_resample against blackjax.smc.resampling.systematic, N = 64 .. 10^6
  scaling     planner time and XLA memory over N (P = 10) and over P (N = 64)
  appendix_i  baseline, MH (P = B = 10, M = 64) and Power-SMC (N = 64) planner-side times over the
              baseline, against 1 + M (G + 1) / 4 and N / s_eff(N); s_eff measured
  maniskill   the ManiSkill bridge's numbers (worldmodels.maniskill.perf.measure) when it is there
  torch_bridge  the torch policy bridge (policies.torch_bridge) against the JAX-native head at N = 64:
              per-chunk overhead inside psmc, the crossing cost, torch calls per plan (bench.perf.torch_bridge)

All times: warm (first call excluded), compile excluded, ``block_until_ready``, medians of
interleaved repetitions (bench.perf.timing).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import importlib
import json
import os
import platform
import sys
import time
import traceback
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import psmc
from bench.options import split_names
from bench.perf import limit as pl
from bench.perf import report as perf_report
from bench.perf import timing as pt
from bench.perf import torch_bridge
from bench.report import cpu_model
from bench.profiles import decoders
from bench.store import RunFolderError, writable_folder, write_text_atomic
from policies import mlp
from policies.binned import make_policy
from policies.toy_policy import load_or_train_toy_policy
from worldmodels.toy import make_world

DESCRIPTION = __doc__


@dataclasses.dataclass(frozen=True)
class PerfProfile:
    """How much to measure. ``full`` aims at ~10 minutes on a 2-core CPU, ``quick`` at ~2."""

    name: str
    rounds: int  # interleaved rounds for the main comparisons
    section_budget_s: float  # stop adding rounds to one comparison after this many seconds
    scaling_n: tuple[int, ...]
    scaling_p: tuple[int, ...]
    resampling_n: tuple[int, ...]
    ladder: bool  # the ladder's middle rungs (bench.perf.limit)
    others_rounds: int
    simulators: bool  # the simulator bridges' sections (maniskill, metaworld)
    particles_n: int = 64  # N of the sections at one size (limit, compile, others, appendix_i, torch_bridge)
    horizon: int = 10


PROFILES = {
    "full": PerfProfile("full", rounds=15, section_budget_s=40.0, scaling_n=(16, 64, 256, 1024, 4096),
                        scaling_p=(2, 5, 10, 20, 40), resampling_n=(64, 1000, 10_000, 100_000, 1_000_000),
                        ladder=True, others_rounds=7, simulators=True),
    "quick": PerfProfile("quick", rounds=7, section_budget_s=12.0, scaling_n=(16, 64, 256), scaling_p=(2, 10),
                         resampling_n=(64, 10_000, 1_000_000), ladder=False, others_rounds=3, simulators=False),
    # for tests: tiny sizes, every section exercised
    "tiny": PerfProfile("tiny", rounds=2, section_budget_s=2.0, scaling_n=(4, 8), scaling_p=(2, 3),
                        resampling_n=(64, 256), ladder=False, others_rounds=1, simulators=False,
                        particles_n=8, horizon=3),
}

SECTIONS = ("limit", "compile", "others", "resampling", "scaling", "appendix_i", "maniskill", "torch_bridge",
            "metaworld")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=writable_folder, default="results/perf",
                        help="output folder (report.md, perf.json, *.png)")
    parser.add_argument("--quick", action="store_true", help="the ~2-minute profile (fewer sizes and repetitions)")
    parser.add_argument("--profile", choices=sorted(PROFILES), default=None,
                        help="explicit profile (full is the default, --quick means quick; tiny is for tests)")
    parser.add_argument("--sections", type=_sections, default=",".join(SECTIONS),
                        help=f"comma-separated subset of {','.join(SECTIONS)}")
    parser.add_argument("--resume", action="store_true",
                        help="keep the sections already in DIR/perf.json (finished without error) and run the rest")
    parser.add_argument("--random-policy-only", action="store_true",
                        help="skip loading/training the BC policy; use a random-weight MLP of the same size")
    parser.set_defaults(_parser=parser)


def _sections(text: str) -> tuple[str, ...]:
    """An argparse type: the sections named in ``text`` (comma or space separated), in the order given."""
    chosen = tuple(split_names([text]))
    bad = [s for s in chosen if s not in SECTIONS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown section {bad[0]!r} (choose from {','.join(SECTIONS)})")
    if not chosen:
        raise argparse.ArgumentTypeError("no section selected")
    return chosen


# ---------------------------------------------------------------- setup

class PerfEnv(NamedTuple):
    """What every section measures with: the toy training world, its initial state, the policies by
    name ("bc" when loaded, "random"), the one the sections use, where it came from, the profile."""

    world: Any
    state0: Any
    policies: dict
    main_policy: str
    policy_source: str
    profile: PerfProfile

    @property
    def policy(self):
        return self.policies[self.main_policy]


def _setup(profile: PerfProfile, random_only: bool) -> PerfEnv:
    world = make_world("training")
    state0 = world.reset(jax.random.key(0))
    bc, source = None, "random-weight MLP (BC policy not loaded)"
    if not random_only:
        try:
            bc = load_or_train_toy_policy(verbose=True)
            source = "BC policy (policies.toy_policy.load_or_train_toy_policy)"
        except Exception as err:  # noqa: BLE001 - the perf run still works with a random MLP
            print(f"bench perf: BC policy unavailable ({type(err).__name__}: {err}); using a random MLP",
                  file=sys.stderr)
    # a random-weight head of the BC policy's shapes (the toy head's defaults without it), fixed seed
    shapes = {} if bc is None else {"fine_index": tuple(int(i) for i in bc.fine_index), "num_bins": bc.num_bins,
                                    "hidden": int(bc.params["w2"].shape[0]), "slot_embed": int(bc.params["w_bin"].shape[1])}
    cfg = mlp.MLPConfig(obs_dim=int(world.obs_dim), chunk_len=world.chunk_len, action_dim=world.action_dim, **shapes)
    low, high = (bc.action_low, bc.action_high) if bc is not None else (-np.ones(world.action_dim), np.ones(world.action_dim))
    random_policy = make_policy(mlp.init(jax.random.key(123), cfg), low, high, cfg.fine_index)
    policies = {"bc": bc, "random": random_policy} if bc is not None else {"random": random_policy}
    return PerfEnv(world, state0, policies, "bc" if bc is not None else "random", source, profile)


def _psmc_config(profile: PerfProfile, num_particles: int, horizon: int | None = None, **fields):
    """Table A1 (the config's defaults) at the sizes measured (and any field a section varies)."""
    return psmc.PowerSMCConfig(num_particles=num_particles, horizon=horizon or profile.horizon, **fields)


# ---------------------------------------------------------------- sections

def section_limit(env: PerfEnv) -> dict:
    """psmc.power_smc / limit at N = 64, P = 10 for each policy; the ladder of psmc's pieces (full profile)."""
    prof, world, s0 = env.profile, env.world, env.state0
    n, p = prof.particles_n, prof.horizon
    cfg = _psmc_config(prof, n, p)
    key = jax.random.key(7)
    programs = {"limit": pl.jit_rung("limit")}
    if prof.ladder:
        programs.update({f"ladder_{rung}": pl.jit_rung(rung) for rung in pl.RUNGS[1:]})
    programs["psmc"] = jax.jit(psmc.power_smc)
    out = {"num_particles": n, "horizon": p, "compile": {}, "policies": {}}
    compiled = {}
    for name, fn in programs.items():
        compiled[name], out["compile"][name] = pt.compile_and_warm(fn, key, env.policy, world, s0, cfg)
        print(f"  compiled {name}: {out['compile'][name]['total_compile_s']:.1f} s", file=sys.stderr, flush=True)
    for pname, pol in env.policies.items():
        cands = {name: (lambda c=c, pol=pol: c(key, pol, world, s0, cfg)) for name, c in compiled.items()}
        for fn in cands.values():  # warm with this policy's weights (same program, new leaves)
            pt.block(fn())
        times = pt.interleaved(cands, prof.rounds, budget_s=prof.section_budget_s)
        res = {name: pt.summary(ts) for name, ts in times.items()}
        ratios = {name: pt.median_ratio(ts, times["limit"]) for name, ts in times.items()}
        out["policies"][pname] = {"times": res, "ratio_to_limit": ratios, "load_average": pt.load_average()}
        print(f"  {pname}: psmc / limit = {ratios['psmc']:.3f}", file=sys.stderr, flush=True)
    return out


def section_compile(env: PerfEnv) -> dict:
    """Cold compile of the Table A1 configuration (toy world, BC policy) and the no-retrace proof."""
    prof, world, s0 = env.profile, env.world, env.state0
    n = prof.particles_n
    pol0, other = env.policy, env.policies["random"]
    traces = {"count": 0}

    def counted(key, policy, world_, state0, config):
        traces["count"] += 1  # runs only when JAX traces (a cache miss), never on a cached call
        return psmc.power_smc(key, policy, world_, state0, config)

    f = jax.jit(counted)
    key = jax.random.key(11)
    first = pt.timed_call(lambda: f(key, pol0, world, s0, _psmc_config(prof, n)))
    calls = [("new key", jax.random.key(12), pol0, _psmc_config(prof, n)),
             ("new policy weights (random MLP)", key, other, _psmc_config(prof, n)),
             ("new alpha = 4.0", key, pol0, _psmc_config(prof, n, alpha=4.0)),
             ("new alpha = 1.5 and new weights", key, other, _psmc_config(prof, n, alpha=1.5))]
    log = []
    for what, k, pol, cfg in calls:
        before = traces["count"]
        t0 = time.perf_counter()
        out = pt.block(f(k, pol, world, s0, cfg))
        log.append({"call": what, "new_traces": traces["count"] - before, "seconds": time.perf_counter() - t0,
                    "finite_log_evidence": bool(np.isfinite(np.asarray(out.log_evidence)))})
    cache_size = f._cache_size() if hasattr(f, "_cache_size") else None
    # component compile times: what in the program takes the XLA time
    states = psmc.smc.broadcast_state(s0, n)
    acts = jnp.zeros((n, world.chunk_len, world.action_dim))
    obs = jax.vmap(world.observe)(states)
    components = () if not prof.ladder else (  # full profile only: 3 more compiles
        ("world.step (vmapped)", lambda w, st, a, k: jax.vmap(w.step)(st, a, jax.random.split(k, n)),
         (world, states, acts, key)),
        ("world.observe (vmapped)", lambda w, st: jax.vmap(w.observe)(st), (world, states)),
        ("policy.logits (vmapped)", lambda pol, o: jax.vmap(pol.logits)(o), (pol0, obs)),
    )
    comp = {name: pt.compile_and_warm(jax.jit(fn), *args)[1]["total_compile_s"] for name, fn, args in components}
    return {"first_call_compile_and_run_s": first, "traces_after_first_call": 1, "calls": log,
            "total_traces": traces["count"], "jit_cache_size": cache_size,
            "component_compile_s": comp, "num_particles": n, "load_average": pt.load_average()}


def section_others(env: PerfEnv) -> dict:
    """psmc against eager torch (bench.perf.torch_reference) and the particles library, same everything."""
    import torch

    from bench.perf import particles as pp
    from bench.perf import torch_reference as tr
    from policies.torch_mlp import TorchMLPHead

    prof, world, s0, pol = env.profile, env.world, env.state0, env.policy
    n, p = prof.particles_n, prof.horizon
    cfg = _psmc_config(prof, n, p)
    key = jax.random.key(21)
    c_psmc, _ = pt.compile_and_warm(jax.jit(psmc.power_smc), key, pol, world, s0, cfg)
    t_pol, t_world = TorchMLPHead(pol), tr.TorchToyWorld(world)
    t_s0 = tr.TorchToyWorld.state_from_jax(s0)
    run_torch = lambda: tr.torch_power_smc(t_pol, t_world, t_s0, cfg)  # noqa: E731
    run_particles = lambda: pp.particles_power_smc(key, pol, world, s0, cfg)  # noqa: E731
    torch_step = pp.TorchChunkStep(pol, world)
    run_particles_torch = lambda: pp.particles_power_smc(key, pol, world, s0, cfg, torch_step=torch_step)  # noqa: E731
    particles_first = pt.timed_call(run_particles)  # compiles its jitted chunk step
    run_torch()
    run_particles_torch()
    cands = {"psmc": lambda: c_psmc(key, pol, world, s0, cfg), "torch_eager": run_torch,
             "particles": run_particles, "particles_torch_step": run_particles_torch}
    times = pt.interleaved(cands, prof.others_rounds, budget_s=4 * prof.section_budget_s, min_rounds=2)
    res = {k: pt.summary(v) for k, v in times.items()}
    speedup = {k: pt.median_ratio(v, times["psmc"]) for k, v in times.items() if k != "psmc"}
    sanity = {"torch_log_evidence": float(run_torch()["log_evidence"]),
              "particles_log_evidence": float(run_particles()["log_evidence"]),
              "psmc_log_evidence": float(np.asarray(c_psmc(key, pol, world, s0, cfg).log_evidence))}
    return {"num_particles": n, "horizon": p, "alpha": float(cfg.alpha), "times": res, "speedup_of_psmc": speedup,
            "torch_threads": torch.get_num_threads(), "torch_version": torch.__version__,
            "particles_version": pp.library_version(), "particles_first_call_s": particles_first,
            "one_run_log_evidence": sanity, "load_average": pt.load_average()}


def section_resampling(env: PerfEnv) -> dict:
    """psmc.systematic_resample(key, log_w, N) against blackjax.smc.resampling.systematic(key, w, N)."""
    import blackjax
    from blackjax.smc import resampling as bres

    prof = env.profile
    rows = []
    f_psmc = jax.jit(psmc.systematic_resample, static_argnums=2)
    f_bj = jax.jit(bres.systematic, static_argnums=2)
    f_bj_log = jax.jit(lambda k, lw, num: bres.systematic(k, jax.nn.softmax(lw), num), static_argnums=2)
    for n in prof.resampling_n:
        lw = jax.random.normal(jax.random.key(n), (n,)) * 2.0
        w = jax.nn.softmax(lw)
        key = jax.random.key(5)
        cands = {"psmc_from_log_weights": lambda lw=lw, n=n: f_psmc(key, lw, n),
                 "blackjax_from_weights": lambda w=w, n=n: f_bj(key, w, n),
                 "blackjax_from_log_weights": lambda lw=lw, n=n: f_bj_log(key, lw, n)}
        for fn in cands.values():  # compiles
            pt.block(fn())
        reps = max(5, min(50, prof.rounds * 3))
        times = pt.interleaved(cands, reps, budget_s=prof.section_budget_s / 4)
        rows.append({"num_particles": n, "times": {k: pt.summary(v) for k, v in times.items()},
                     "psmc_over_blackjax": pt.median_ratio(times["psmc_from_log_weights"],
                                                           times["blackjax_from_weights"]),
                     "psmc_over_blackjax_from_log_weights": pt.median_ratio(
                         times["psmc_from_log_weights"], times["blackjax_from_log_weights"])})
    return {"rows": rows, "blackjax_version": getattr(blackjax, "__version__", "unknown"),
            "load_average": pt.load_average()}


def section_scaling(env: PerfEnv) -> dict:
    """psmc planner time and XLA memory over N (P = 10) and over P (N = 64)."""
    prof, world, s0, pol = env.profile, env.world, env.state0, env.policy
    base_n = prof.particles_n
    configs = [(n, prof.horizon) for n in prof.scaling_n] + [(base_n, p) for p in prof.scaling_p]
    rows = []
    for n, p in dict.fromkeys(configs):  # each (N, P) once, in order
        cfg = _psmc_config(prof, n, p)
        key = jax.random.key(31)
        c, info = pt.compile_and_warm(jax.jit(psmc.power_smc), key, pol, world, s0, cfg)
        budget = prof.section_budget_s / 2
        single = info["first_call_s"] > budget  # a big config: its first post-compile call is the measurement
        if single:
            times = [info["first_call_s"]]
        else:
            reps = max(2, min(prof.rounds, int(budget / max(info["first_call_s"], 1e-3))))
            times = pt.interleaved({"psmc": lambda c=c, cfg=cfg: c(key, pol, world, s0, cfg)}, reps,
                                   budget_s=budget, min_rounds=2)["psmc"]
        rows.append({"num_particles": n, "horizon": p, **pt.summary(times), "single_call": single,
                     "per_particle_chunk_us": pt.median(times) / (n * p) * 1e6,
                     "compile_s": info["total_compile_s"], "memory": info["memory"]})
        print(f"  scaling N={n} P={p}: {pt.median(times) * 1e3:.1f} ms", file=sys.stderr, flush=True)
    return {"rows": rows, "peak_rss_bytes": pt.peak_rss_bytes(), "load_average": pt.load_average()}


def baseline_planner(key, policy, world, state0, temperature, horizon: int):
    """Single-trajectory decoding of a P-chunk plan (Appendix I's baseline): sample_chunk at T, step."""
    def chunk(state, k):
        k_tok, k_world = jax.random.split(k)
        tokens = psmc.sample_chunk(k_tok, policy, world.observe(state), temperature)
        state, _ = world.step(state, policy.decode(tokens), k_world)
        return state, tokens

    return jax.lax.scan(chunk, state0, jax.random.split(key, horizon))


def section_appendix_i(env: PerfEnv) -> dict:
    """Appendix I measured: planner-side times over the baseline, and s_eff(N) = N tau(1) / tau(N)."""
    prof, world, s0, pol = env.profile, env.world, env.state0, env.policy
    p = prof.horizon
    n = prof.particles_n
    moves = 4 if prof.name == "tiny" else 64
    block = p
    key = jax.random.key(41)
    cfg = _psmc_config(prof, n, p)
    mh_cfg = psmc.MHConfig(horizon=p, block_size=block, num_steps=moves)  # alpha, temperature: Table A1
    temp = jnp.float32(decoders()[0].temperature)  # the baseline's T = 0.6
    progs = {
        "baseline": (jax.jit(functools.partial(baseline_planner, horizon=p)), (key, pol, world, s0, temp)),
        "mh": (jax.jit(psmc.mh_plan), (key, pol, world, s0, mh_cfg)),
        "psmc": (jax.jit(psmc.power_smc), (key, pol, world, s0, cfg)),
        "limit_n1": (pl.jit_rung("limit"), (key, pol, world, s0, _psmc_config(prof, 1, p))),
        f"limit_n{n}": (pl.jit_rung("limit"), (key, pol, world, s0, cfg)),
    }
    cands = {}
    for name, (fn, args) in progs.items():
        compiled, _ = pt.compile_and_warm(fn, *args)
        cands[name] = functools.partial(compiled, *args)
    times = pt.interleaved(cands, prof.rounds, budget_s=2 * prof.section_budget_s)
    measured = {name: pt.median_ratio(ts, times["baseline"]) for name, ts in times.items()}
    s_eff = n * pt.median(times["limit_n1"]) / pt.median(times[f"limit_n{n}"])
    g = p / block
    mh_out = cands["mh"]()
    # exact expectation for this implementation: r ~ Unif{0..L-1}, regenerated suffix L - r
    expected_chunks_mh = p + moves * sum((min((b + 1) * block, p) + 1) / 2 for b in range(int(-(-p // block))))
    return {
        "horizon": p, "block_size": block, "mh_moves": moves, "num_particles": n,
        "times": {k: pt.summary(v) for k, v in times.items()},
        "measured_over_baseline": {"mh": measured["mh"], "psmc": measured["psmc"]},
        "predicted_over_baseline": {"mh_paper": 1 + moves * (g + 1) / 4,
                                    "mh_this_implementation": expected_chunks_mh / p,
                                    "psmc": n / s_eff},
        "s_eff": s_eff, "mh_acceptance_rate": float(mh_out.acceptance_rate),
        "limit_n1_over_baseline": measured["limit_n1"], "load_average": pt.load_average(),
    }


def _simulator_bridge(module: str) -> dict:
    """{"available": True, **module.measure()}, or why not (the simulator's extra not installed, or it
    failed): reported, never breaking the perf run."""
    try:
        return {"available": True, **importlib.import_module(module).measure()}
    except Exception as err:  # noqa: BLE001 - report, never break the perf run
        return {"available": False, "reason": f"{module}: {type(err).__name__}: {err}",
                "traceback": traceback.format_exc(limit=3)}


SECTION_FUNCTIONS = {"limit": section_limit, "compile": section_compile, "others": section_others,
                     "resampling": section_resampling, "scaling": section_scaling, "appendix_i": section_appendix_i,
                     "maniskill": lambda env: _simulator_bridge("worldmodels.maniskill.perf"),
                     "torch_bridge": torch_bridge.measure,
                     "metaworld": lambda env: _simulator_bridge("worldmodels.metaworld.perf")}
assert tuple(SECTION_FUNCTIONS) == SECTIONS  # one function per section, in the report's order


# ---------------------------------------------------------------- driver

def machine_info() -> dict:
    return {"date": datetime.date.today().isoformat(), "platform": platform.platform(),
            "machine": platform.machine(), "cpu_count": os.cpu_count(), "cpu_model": cpu_model(),
            "python": platform.python_version(),
            "jax": jax.__version__, "devices": [str(d) for d in jax.devices()],
            "load_average_start": pt.load_average()}


def run(out_dir: Path, profile: PerfProfile, sections: tuple[str, ...], random_only: bool = False,
        command: str = "", resume: bool = False) -> dict:
    """Runs the chosen sections, writing ``perf.json`` after each and the report at the end."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    env = _setup(profile, random_only)
    results = {"meta": {**machine_info(), "profile": dataclasses.asdict(profile), "command": command,
                        "policy_source": env.policy_source, "sections": list(sections)}}
    json_path = out_dir / "perf.json"
    if resume and json_path.exists():
        old = json.loads(json_path.read_text())
        old_profile = old.get("meta", {}).get("profile", {}).get("name")
        if old_profile != profile.name:
            raise RunFolderError(f"--resume: {json_path} holds profile {old_profile!r}, not {profile.name!r}")
        kept = [k for k in SECTIONS if k in old and "error" not in old[k]]
        results.update({k: old[k] for k in kept})
        results["meta"]["resumed_sections"] = kept
        results["meta"]["first_started"] = old["meta"].get("first_started", old["meta"].get("date"))

    def save():
        results["meta"]["elapsed_s"] = time.perf_counter() - t_start
        write_text_atomic(str(json_path), json.dumps(results, indent=2, default=float))

    for name in sections:
        if name in results:
            print(f"bench perf: {name}: kept from {json_path} (--resume)", file=sys.stderr, flush=True)
            continue
        print(f"bench perf: {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            if name in ("maniskill", "metaworld") and not profile.simulators:
                results[name] = {"available": False, "reason": f"skipped in the {profile.name} profile"}
            else:
                results[name] = SECTION_FUNCTIONS[name](env)
        except Exception as err:  # noqa: BLE001 - one broken section must not lose the others
            results[name] = {"error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()}
            print(f"bench perf: section {name} failed: {err}", file=sys.stderr)
        results[name]["section_seconds"] = time.perf_counter() - t0
        save()
    results["meta"]["load_average_end"] = pt.load_average()
    save()
    perf_report.write_report(results, out_dir)
    print(f"bench perf: wrote {out_dir / 'report.md'}, {json_path} and plots "
          f"({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    return results


def main(args: argparse.Namespace) -> int:
    name = args.profile or ("quick" if args.quick else "full")
    if args.profile and args.quick and args.profile != "quick":
        args._parser.error(f"argument --profile: {args.profile!r} disagrees with --quick")
    command = " ".join(["python -m bench perf", *sys.argv[2:]])
    run(Path(args.out), PROFILES[name], args.sections, args.random_policy_only, command, args.resume)
    return 0
