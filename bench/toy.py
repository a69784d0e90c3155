"""``python -m bench toy``: the closed-loop OOD benchmark on the analytic toy pick-and-place world.

World: ``worldmodels.toy`` (16 settings mirroring paper.md E.1: training, 5 vision, 7 semantic,
3 execution), made clonable (``worldmodels.clone``: its random stream lives in its state); the
planners' world model is ``--world-model clone`` (the environment itself, paper.md's setting,
default), ``resampled`` (the same simulator with noise redrawn from the planner's keys) or ``learned`` (a
dynamics model trained from logged transitions, ``worldmodels/learned/model.py``; its quality per setting is
written to model_quality.md); policy: the BC-trained binned chunk policy of ``policies.toy_policy`` (trained on the
training setting only, cached under --policy-cache). Methods, metrics, tables, intervals, plot and
resume are the generic ones of ``bench.experiment``.
"""
from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp

from bench.experiment import pytree_fingerprint, run_and_report
from bench.options import add_policy_options, add_run_options, experiment_from_args, refuse_given
from bench.profiles import PROFILES
from bench.report import build_report
from policies import mlp
from policies.binned import BinnedChunkPolicy
from policies.toy_policy import load_or_train_toy_policy
from policies.validate import positive_int
from worldmodels import toy
from worldmodels.clone import ResampledWorld, clonable
from worldmodels.learned.quality import write_quality_report
from worldmodels.learned.train import planner_models

DESCRIPTION = __doc__ + """
Examples:
  python -m bench toy --profile quick --out results/toy-quick            # what `make bench` runs
  python -m bench toy --profile quick --out results/toy-quick --resume   # continue after a kill
  python -m bench toy --profile paper --settings execution --methods baseline mh psmc
  python -m bench toy --world-model resampled --replan-every 1 --out results/toy-resampled-r1
  python -m bench toy --out results/toy-quick --report-only              # tables from what is on disk
"""


def toy_axes() -> dict:
    """axis -> [setting, ...] of the toy world (paper.md E.1's settings, in the order of Tables A2-A5)."""
    return {a: list(ss) for a, ss in toy.AXES.items()}


# What `--world-model learned` runs unless told otherwise: the best configuration measured
# (docs/learned_world_model.md, "Levers"). The paper's protocol in the model (one plan per episode, one
# model, exploration data only) is `--replan-every 10 --horizon 10 --learned-members 1 --learned-rounds 0`.
LEARNED_DEFAULTS = {"replan_every": 1, "horizon": 3, "learned_members": 5, "learned_rounds": 0}
LEARNED_MODEL_DEFAULTS = {"learned_model": "default", "learned_cache": ".cache/worldmodels"}  # no lever: plain defaults


def apply_learned_defaults(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Fills the options of LEARNED_DEFAULTS and LEARNED_MODEL_DEFAULTS that were not given when --world-model is
    learned; refuses the learned model's own options with another world model (exit 2, naming the option: each was
    dropped without a word)."""
    if args.world_model != "learned":
        refuse_given(parser, args, ("learned_model", "learned_members", "learned_rounds", "learned_cache"),
                     "needs --world-model learned")
        return
    for name, value in {**LEARNED_DEFAULTS, **LEARNED_MODEL_DEFAULTS}.items():
        if getattr(args, name) is None:
            setattr(args, name, value)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_run_options(parser, run="toy", profiles=PROFILES, default_profile="quick", axes=toy_axes(),
                    world_models=("clone", "resampled", "learned"))
    add_policy_options(parser, what="toy policy", trained_where="trained there", backends=("jax-mlp", "torch-mlp"))
    parser.add_argument("--learned-model", choices=("default", "tiny"), default=None,
                        help="with --world-model learned: the model's training preset (worldmodels/learned/train.py; "
                             "tiny = a plumbing check), trained on the training setting if not cached.")
    parser.add_argument("--learned-members", type=positive_int(), default=None, metavar="K",
                        help="with --world-model learned: an ensemble of K models (bootstrap resamples, own initial "
                             "weights; worldmodels/learned/ensemble.py), one member drawn per particle and chunk "
                             f"(default {LEARNED_DEFAULTS['learned_members']}).")
    parser.add_argument("--learned-rounds", type=positive_int(0), default=None, metavar="R",
                        help="with --world-model learned: R rounds of data aggregation: Power-SMC (N=64, P=3) plans "
                             "in the model and acts in the real training setting for 256 episodes, their transitions "
                             f"join the data, the model is refitted (default {LEARNED_DEFAULTS['learned_rounds']}; 0: "
                             "exploration data only).")
    parser.add_argument("--learned-cache", default=None, metavar="DIR",
                        help="with --world-model learned: where the model is cached (.npz + JSON; default "
                             f"{LEARNED_MODEL_DEFAULTS['learned_cache']}).")
    parser.set_defaults(_parser=parser)


def load_policy(args: argparse.Namespace, command: str = "bench toy"):
    """The toy policy the options name: the BC-trained one (cached in --policy-cache) or, with
    ``--policy-init random``, the same head with untrained weights; the log lines start with ``command``."""
    if args.policy_init == "random":
        print(f"{command}: --policy-init random: untrained weights, a plumbing check only", file=sys.stderr)
        params = mlp.init(jax.random.PRNGKey(args.policy_seed), mlp.MLPConfig())
        return BinnedChunkPolicy(params, -jnp.ones(3, jnp.float32), jnp.ones(3, jnp.float32))

    print(f"{command}: loading (or training) the toy policy in {args.policy_cache} ...", file=sys.stderr)
    return load_or_train_toy_policy(cache_dir=args.policy_cache, seed=args.policy_seed, verbose=True)


def attach_toy_world(exp, policy, args: argparse.Namespace):
    """Puts the toy world (one cached ``make_world`` per setting), ``policy`` and their fingerprints
    (config.json's ``world`` / ``policy``) on ``exp``; returns ``world_for_setting``. Shared by
    ``bench toy`` and ``bench sweep``."""
    worlds: dict = {}

    def world_for_setting(name: str):
        if name not in worlds:
            worlds[name] = toy.make_world(name)
        return worlds[name]

    exp.world_for_setting = world_for_setting
    exp.policy = policy
    exp.world_info = {"name": "toy", "episode_steps": int(toy.EPISODE_STEPS), "chunk_len": int(toy.CHUNK_LEN),
                      "fingerprint": pytree_fingerprint([toy.make_world(s) for s in toy.SETTINGS])}
    exp.policy_info = {"name": f"toy_policy ({args.policy_init})", "seed": args.policy_seed,
                       "fingerprint": pytree_fingerprint(policy)}
    return world_for_setting


def main(args: argparse.Namespace) -> int:
    parser = args._parser
    apply_learned_defaults(parser, args)
    prepared = experiment_from_args(parser, args, run="toy", profiles=PROFILES, axes=toy_axes())
    if prepared is None:
        return 0
    exp, out = prepared

    policy = load_policy(args)
    if args.policy == "torch-mlp":  # the same head and weights in torch, through policies.torch_bridge
        from policies.torch_mlp import torch_mlp_policy

        policy = torch_mlp_policy(policy)
    world_for_setting = attach_toy_world(exp, policy, args)
    if args.policy != "jax-mlp":  # (jax-mlp runs keep the config they had before --policy existed)
        exp.policy_info["logits"] = args.policy
    if args.world_model == "learned":  # plan in a model trained from data (worldmodels/learned/model.py)
        exp.model_world_for_setting, info, params = planner_models(
            policy, exp.policy_info["fingerprint"], world_for_setting, args.learned_cache, args.learned_model,
            members=args.learned_members, aggregation_rounds=args.learned_rounds, verbose=True)
        exp.world_info["learned_model"] = {**info, "fingerprint": pytree_fingerprint(params)}

    def report(exp, store):  # the learned model's quality per setting first, then the run's report
        if args.world_model == "learned":  # model quality per setting: model_quality.md / .json
            write_quality_report(out, lambda s: clonable(world_for_setting(s)),
                                 {"learned": exp.model_world_for_setting,
                                  "resampled": lambda s: ResampledWorld(world_for_setting(s))},
                                 policy, exp.settings, exp.episodes, exp.seed, exp.world_info["learned_model"],
                                 exp.axes)
        return build_report(exp, store, num_resamples=args.bootstrap, make_plot=not args.no_plot)

    run_and_report(exp, out, args, report)
    return 0
