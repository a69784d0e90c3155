"""Command-line options shared by the closed-loop runs (toy, ManiSkill, Meta-World; the sweep takes the
output, execution, settings and policy groups): ``add_run_options`` adds them to a subparser,
``experiment_from_args`` validates them against the run's profiles, methods and settings and reports a
bad value with ``parser.error`` (exit 2, naming the option) before any work starts."""
from __future__ import annotations

import argparse
from typing import Mapping, Sequence

from bench.executors import Execution
from bench.experiment import Experiment, run_config
from bench.profiles import Profile
from bench.report import build_report
from bench.store import Difference, RunStore, config_mismatch, writable_folder
from policies.validate import positive_int, seed_int
from worldmodels.ray_cluster import host_port, probe_cluster_to_join

POLICY_INITS = ("trained", "random")  # --policy-init


def split_names(given: Sequence[str]) -> list[str]:
    """The names in an option's values, each space or comma separated: ["a,b", "c"] -> ["a", "b", "c"]."""
    return [n for g in given for n in g.replace(",", " ").split()]


WORLD_MODEL_HELP = {
    "clone": "the planner's model is the environment itself, state and random stream copied, so an executed "
             "plan unfolds as imagined (paper.md's setting)",
    "resampled": "the same simulator with its random draws redrawn from the planner's keys",
    "learned": "a dynamics model trained from logged transitions (worldmodels/learned/model.py); unless given, "
               "--replan-every, --horizon and the --learned-* options take the best configuration measured "
               "(bench/toy.py LEARNED_DEFAULTS)",
}


def add_run_options(parser: argparse.ArgumentParser, *, run: str, profiles: Mapping[str, Profile],
                    default_profile: str, axes: Mapping[str, Sequence[str]],
                    world_models: Sequence[str] = ("clone", "resampled")) -> None:
    methods = list(profiles[default_profile].method_names)
    optional = [m.name for m in profiles[default_profile].optional]
    p_help = "; ".join(p.note for p in profiles.values())
    parser.add_argument("--profile", choices=list(profiles), default=default_profile,
                        help=f"scale of the run (default: {default_profile}). {p_help}.")
    parser.add_argument("--methods", nargs="+", action="extend", metavar="M", default=None,
                        help=f"methods to run, space or comma separated, in table order (default: all): "
                             f"{', '.join(methods)}. baseline/lt0.4/lt0.25 decode one chunk per boundary at "
                             "temperature 0.6/0.4/0.25; mh = suffix-regeneration MH (Algorithm A2); "
                             "psmc = chunk-level Power-SMC (Algorithm A1)."
                             + (f" Also available when named: {', '.join(optional)} (mh-alpha4: MH with "
                                "alpha=4.0, paper.md Appendix J)." if optional else ""))
    add_settings_option(parser, axes)
    parser.add_argument("--episodes", type=positive_int(), default=None, metavar="N",
                        help="episodes per setting and method, indices 0..N-1 (default: the profile's; "
                             "episode i has the same initial state for every method).")
    parser.add_argument("--replan-every", type=positive_int(), default=None, metavar="R",
                        help="planners (psmc, mh) execute R chunks of each plan before replanning "
                             "(default: the profile's, the planning horizon P=10: one plan per 80-step "
                             "episode as in the paper; 1 = receding horizon). Decoding always replans every chunk.")
    parser.add_argument("--horizon", type=positive_int(), default=None, metavar="P",
                        help="planning horizon of the planners in chunks (default: the profile's, P=10 as in "
                             "Table A1); psmc's ramp and mh's block scale with it (bench.profiles.Profile.with_horizon). "
                             "Recorded in config.json with the methods' parameters.")
    parser.add_argument("--world-model", choices=list(world_models), default=world_models[0],
                        help=f"the planners' world model (default: {world_models[0]}): "
                             + "; ".join(f"{w} = {WORLD_MODEL_HELP[w]}" for w in world_models)
                             + ". Recorded in config.json; a resume with another value is refused.")
    add_output_options(
        parser, default_out=None,
        out_help=f"output folder (default: results/{run}-<profile>): config.json, one JSON per episode under "
                 "episodes/, results.md, summary.json, summary.png.",
        resume_help="continue the run in --out: finished episodes are kept and never rerun, missing ones run. "
                    "Refused if the folder's config.json (profile, method parameters, seed, replan interval, world "
                    "model, world, policy weights) differs; --episodes/--settings/--methods may differ (they only "
                    "select episodes).")
    add_execution_options(parser)


def add_settings_option(parser: argparse.ArgumentParser, axes: Mapping[str, Sequence[str]]) -> None:
    """--settings: setting names, axis names or 'all' (resolved by ``expand_names``)."""
    settings = [s for ss in axes.values() for s in ss]
    parser.add_argument("--settings", nargs="+", action="extend", metavar="S", default=None,
                        help="settings to run: setting names, axis names (" + ", ".join(axes) +
                             ") or 'all' (default: all " + str(len(settings)) + "): " + ", ".join(settings) + ".")


def add_output_options(parser: argparse.ArgumentParser, *, default_out: str | None, out_help: str,
                       resume_help: str) -> None:
    """Where a run writes and how it reports (every closed-loop run and the sweep): --out, --resume,
    --seed, --bootstrap, --stop-after, --report-only, --no-plot, --no-progress."""
    parser.add_argument("--out", type=writable_folder, default=default_out, metavar="DIR", help=out_help)
    parser.add_argument("--resume", action="store_true", help=resume_help)
    parser.add_argument("--seed", type=seed_int(), default=0,
                        help="seed of the episode keys (initial states, environment and planner noise), 0 .. 2**32-1 "
                             "(default 0).")
    parser.add_argument("--bootstrap", type=positive_int(), default=2000, metavar="B",
                        help="bootstrap resamples for the 95%% intervals (default 2000).")
    parser.add_argument("--stop-after", type=positive_int(), default=None, metavar="K",
                        help="stop cleanly after K new episodes (a time-boxed run; continue with --resume).")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: rebuild the reports of the selection (--settings/--methods/--episodes) "
                             "from the episodes already in --out.")
    parser.add_argument("--no-plot", action="store_true", help="do not write the PNG plots.")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr.")


def add_execution_options(parser: argparse.ArgumentParser) -> None:
    """Where and how episodes run (``bench.executors``; never part of a run's config, so a run may
    switch between resumes): --executor, --ray-address, --batch-episodes, --batch-mode, --latency-episodes."""
    group = parser.add_argument_group("execution (results do not depend on these; a resumed run may change them)")
    group.add_argument("--executor", choices=("local", "ray"), default="local",
                       help="where the episodes run (where a simulator benchmark's simulators step is its --backend). "
                            "local: this process (default). ray: every work unit (setting x episode shard for "
                            "serial episodes, setting x method x batch for batched ones) is a Ray task; ray.init() "
                            "starts a local cluster unless --ray-address names one. The driver writes every "
                            "episode into --out as it arrives; a unit whose worker dies is retried.")
    group.add_argument("--ray-address", default=None, metavar="ADDR",
                       help="join an existing Ray cluster (e.g. 'auto' or 'HOST:6379'; needs --executor ray).")
    group.add_argument("--batch-episodes", type=positive_int(), default=None, metavar="B",
                       help="run B episodes at a time as one jitted program (bench.batched: toy, tabular, learned; "
                            "ManiSkill too, where --batch-mode vmap makes each chunk one simulator call for the "
                            "whole batch). Episodes are the serial runner's; latency comes from the "
                            "serially run --latency-episodes subset, throughput from the batches.")
    group.add_argument("--batch-mode", choices=("map", "vmap"), default=None,
                       help="with --batch-episodes: map = loop over the episodes inside the program, bit for bit "
                            "the serial runner's records (default); vmap = vectorised over episodes (for "
                            "accelerators; float diagnostics can differ in the last bits).")
    group.add_argument("--latency-episodes", type=positive_int(0), default=None, metavar="S",
                       help="with --batch-episodes: episodes 0..S-1 of every setting run serially, methods "
                            "interleaved, for the latency column (default 4; 0: no latency).")


def expand_names(parser, option: str, given: Sequence[str] | None, known: Sequence[str],
                 groups: Mapping[str, Sequence[str]] | None = None) -> tuple[str, ...]:
    """The names ``given`` to ``option`` (names of ``known``, of ``groups`` or 'all') in the order of ``known``,
    without duplicates; all of ``known`` when the option is not given (None). A bad name or an empty selection (e.g.
    "--settings ,", or a Meta-World setting none of the tasks has) is a parser error."""
    if given is None:
        return tuple(known)
    groups = groups or {}
    wanted = set()
    for item in split_names(given):
        if item == "all":
            wanted.update(known)
        elif item in groups:
            wanted.update(groups[item])
        elif item in known:
            wanted.add(item)
        else:
            parser.error(f"argument {option}: unknown name {item!r} (choose from "
                         f"{', '.join(dict.fromkeys([*known, *groups, 'all']))})")  # 'training': a setting and an axis
    if not wanted:
        parser.error(f"argument {option}: no {option[2:-1]} selected")
    return tuple(n for n in known if n in wanted)


def experiment_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace, *, run: str,
                         profiles: Mapping[str, Profile], axes: Mapping[str, Sequence[str]], report=None,
                         world_info: Mapping | None = None):
    """The validated ``Experiment`` and output folder of a run (the folder checked by ``check_run_folder``;
    ``world_info``: config.json's world where the options alone fix it, checked then too); ``None`` after
    ``--report-only``.

    With ``--report-only`` the report of the episodes already in ``--out`` is printed (under the
    profile recorded there: ``report(exp, store) -> markdown``, the run's own as in ``run_and_report``;
    default bench.report's ``build_report``) and nothing runs.
    """
    profile = profiles[args.profile]
    if args.horizon is not None:
        profile = profile.with_horizon(args.horizon)
    methods = (expand_names(parser, "--methods", args.methods, profile.all_method_names) if args.methods
               else profile.method_names)
    settings = expand_names(parser, "--settings", args.settings, [s for ss in axes.values() for s in ss], axes)
    replan = args.replan_every if args.replan_every is not None else profile.replan_every
    for m in methods:
        chunks = profile.method(m).plan_chunks
        if chunks > 1 and replan > chunks:
            parser.error(f"argument --replan-every: {replan} exceeds the planning horizon of {m} ({chunks} chunks)")
    out = args.out or f"results/{run}-{profile.name}"
    exp = Experiment(run=run, profile=profile, methods=methods, settings=settings, axes=axes,
                     episodes=args.episodes if args.episodes is not None else profile.episodes, seed=args.seed,
                     replan_every=replan, world_model=args.world_model, execution=execution_from_args(parser, args),
                     world_info=world_info)
    if args.report_only:
        store = report_only_store(exp, out, profiles, args)
        print(report(exp, store) if report is not None else
              build_report(exp, store, num_resamples=args.bootstrap, make_plot=not args.no_plot))
        return None
    check_run_folder(out, exp, args)
    return exp, out


def check_run_folder(out: str, exp: Experiment, args: argparse.Namespace) -> None:
    """The folder's checks before the policy is loaded or trained (minutes; Meta-World: 15-20) and the simulators
    start: ``RunStore.check_open``'s (no run there without --resume; the same config with it), the world left to
    ``RunStore.open`` unless ``exp.world_info`` is set, the policy's fingerprint always (it does not exist yet); then
    the folder's policy against --policy-seed and --policy-init (config.json's policy "seed" and the "(trained)" /
    "(random)" its name ends with)."""
    later = ("policy",) if exp.world_info else ("world", "policy")
    stored = RunStore.check_open(out, run_config(exp), args.resume, later=later).get("policy") or {}
    diffs = []
    if "seed" in stored and stored["seed"] != args.policy_seed:
        diffs.append(Difference("policy.seed", f"policy.seed (--policy-seed): {stored['seed']!r} in the folder, "
                                               f"{args.policy_seed!r} now"))
    init = str(stored.get("name", "")).rpartition("(")[2].rstrip(")")
    if init in POLICY_INITS and init != args.policy_init:
        diffs.append(Difference("policy.name", f"policy.name (--policy-init): {stored['name']!r} in the folder, "
                                               f"{args.policy_init!r} now"))
    if diffs:
        raise config_mismatch(out, diffs)


def report_only_store(exp, out: str, profiles: Mapping[str, Profile], args: argparse.Namespace):
    """``--report-only``: the run folder ``out`` opened for reading, ``exp`` set to the profile recorded
    there and, unless --episodes was given, to every episode on disk (whatever the CLI's default)."""
    store = RunStore.open_readonly(out, run=exp.run)
    exp.profile = profiles.get(store.config.get("profile"), exp.profile)
    if args.episodes is None:
        found = [max(store.finished(s, m), default=-1) + 1 for s in exp.settings for m in exp.methods]
        exp.episodes = max(found + [1])
    return store


POLICY_BACKEND_HELP = {
    "jax-mlp": "the chunk head in JAX (policies.mlp)",
    "torch-mlp": "the same head and weights ported to torch (policies.torch_mlp), called through the torch "
                 "bridge (policies.torch_bridge: one torch forward per chunk for all particles)",
}


RAY_SHARD_EPISODES = 8  # serial episodes per Ray task: what a dying worker can lose


def probe_ray_cluster(parser: argparse.ArgumentParser, address: str | None) -> None:
    """Refuses the Ray cluster a run would join (``address``, else the RAY_ADDRESS variable) where none answers, with
    a ConnectionError naming it, for a run to call before its long work (the policy's training, the simulators);
    a RAY_ADDRESS of no form Ray reads is a parser error."""
    try:
        probe_cluster_to_join(address)
    except ValueError as err:
        parser.error(str(err))


def execution_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """The ``bench.executors.Execution`` of the options, or None for the default (serial, here). With --executor
    ray, the cluster to join (--ray-address, else the RAY_ADDRESS variable) is probed here: where none answers, a
    ConnectionError naming it comes before the policy is trained (minutes) and the simulators start;
    ``--report-only`` needs no cluster and does not probe it."""
    if args.executor != "ray":
        refuse_given(parser, args, ("ray_address",), "needs --executor ray")
    if args.ray_address is not None:
        try:
            host_port(args.ray_address)
        except ValueError as err:
            parser.error(f"argument --ray-address: {err}")
    if args.batch_episodes is None:  # they were dropped without a word
        refuse_given(parser, args, ("batch_mode", "latency_episodes"), "needs --batch-episodes")
    batching = {k: getattr(args, k) for k in ("batch_mode", "latency_episodes") if getattr(args, k) is not None}
    if args.executor == "ray" and not args.report_only:
        probe_ray_cluster(parser, args.ray_address)
    if args.executor == "local" and args.batch_episodes is None:
        return None
    return Execution(executor=args.executor, ray_address=args.ray_address, batch_episodes=args.batch_episodes,
                     shard_episodes=RAY_SHARD_EPISODES if args.executor == "ray" else None, **batching)


def refuse_given(parser: argparse.ArgumentParser, args: argparse.Namespace, dests: Sequence[str], why: str) -> None:
    """A parser error "argument --NAME: why" for the first option of ``dests`` that was given, for the caller to call
    where the run would not read them (they were dropped without a word). Such options default to None, so that a
    given one is seen; the run fills in the default."""
    given = [d for d in dests if getattr(args, d) is not None]
    if given:
        parser.error(f"argument --{given[0].replace('_', '-')}: {why}")


def check_backend_options(parser: argparse.ArgumentParser, args: argparse.Namespace,
                          read_by: Mapping[str, Sequence[str]]) -> None:
    """``refuse_given`` for an option given with a --backend that never reads it (the simulators' runs);
    ``read_by``: an option's dest -> the backends that read it."""
    for dest, backends in read_by.items():
        if args.backend not in backends:
            refuse_given(parser, args, (dest,), f"read by --backend {' or '.join(backends)} only, "
                                                f"not by --backend {args.backend}")


def add_policy_options(parser: argparse.ArgumentParser, *, what: str, trained_where: str,
                       backends: Sequence[str] = ()) -> None:
    """``--policy-cache``, ``--policy-seed``, ``--policy-init`` (and ``--policy`` when ``backends`` are
    given): which base policy a run uses.

    ``what`` names the policy in the help ("toy policy"); ``trained_where`` says what happens when
    the cache is empty ("trained there"); ``backends`` are the ``POLICY_BACKEND_HELP`` names the run
    accepts for ``--policy`` (the first is the default).
    """
    if backends:
        parser.add_argument("--policy", choices=list(backends), default=backends[0],
                            help=f"who computes the {what}'s logits (default: {backends[0]}): "
                                 + "; ".join(f"{b} = {POLICY_BACKEND_HELP[b]}" for b in backends)
                                 + ". Recorded in config.json (the weights' fingerprint differs too).")
    parser.add_argument("--policy-cache", default=".cache/policies", metavar="DIR",
                        help=f"where the BC-trained {what} is cached (.npz + JSON); {trained_where} if absent "
                             "(default: .cache/policies).")
    parser.add_argument("--policy-seed", type=seed_int(), default=0,
                        help=f"training seed of the {what}, 0 .. 2**32-1 (default 0).")
    parser.add_argument("--policy-init", choices=POLICY_INITS, default="trained",
                        help=f"trained: the BC-trained {what} (default). random: the same chunk head with "
                             "untrained random weights (seed --policy-seed), for plumbing checks only; its "
                             "results mean nothing and the run's config records it.")
