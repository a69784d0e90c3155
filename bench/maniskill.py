"""``python -m bench maniskill``: the closed-loop benchmark on ManiSkill3 PickCube-v1 (real simulator).

World: ``worldmodels.maniskill.settings`` (training, the execution axis of paper.md E.1: unseen
cube/goal positions outside the training square, randomised initial robot pose, cube moved at step
5; and a dynamics axis: a steel cube, a slippery cube), physics-only on the CPU through the bridge's
worker pool. The planners' world model (``--world-model``) is the simulator restored to the real
state with the episode's random stream (``clone``, default: the reposition target and any action
noise are the environment's) or with them redrawn from the planner's keys (``resampled``).
Policy: the binned MLP chunk head BC-trained on scripted-expert demonstrations of the
training setting (``policies.maniskill_policy``, cached under --policy-cache). Methods, metrics,
tables, intervals, plot and resume are the generic ones of ``bench.experiment``.
"""
from __future__ import annotations

import argparse
import sys

from bench.experiment import pytree_fingerprint, run_and_report
from bench.methods import MethodSpec
from bench.options import add_policy_options, add_run_options, check_backend_options, experiment_from_args
from bench.profiles import PAPER_PSMC, SIMULATOR_SMOKE, Profile, decoders, table_a1
from policies.maniskill_policy import ManiSkillTrainConfig, load_or_train, random_chunk_policy
from policies.validate import positive_int
from worldmodels.maniskill import settings as ms
from worldmodels.maniskill.settings import AXES, CHUNK_LEN, SettingWorld, make_base_world

QUICK_EPISODES = 4  # sized to ~30 min on the shared 2-core machine (docs/maniskill.md: psmc N=64 ~1 min/episode)


QUICK = Profile(
    name="quick", episodes=QUICK_EPISODES,
    methods=decoders() + (MethodSpec.power_smc("psmc", **PAPER_PSMC),),  # Table A1: N=64, P=10
    replan_every=10,
    note=(f"quick scale: {QUICK_EPISODES} episodes per setting and method (paper: 128), psmc at Table A1 "
          f"(N={PAPER_PSMC['num_particles']}, P=10); no mh (serial, one simulator call per move)"),
)
FULL = table_a1("full", 128, "full scale: 128 episodes per setting and method, Table A1 settings (N=64; mh M=64): "
                "hours on a CPU")
SMOKE = SIMULATOR_SMOKE
PROFILES = {p.name: p for p in (QUICK, FULL, SMOKE)}

DESCRIPTION = __doc__ + """
Examples:
  python -m bench maniskill --profile quick --out results/maniskill-quick            # ~30 min here
  python -m bench maniskill --profile quick --out results/maniskill-quick --resume   # after a kill
  python -m bench maniskill --profile full --methods baseline mh psmc --settings execution
  python -m bench maniskill --out results/maniskill-quick --report-only
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_run_options(parser, run="maniskill", profiles=PROFILES, default_profile="quick", axes=AXES)
    add_policy_options(parser, what="PickCube policy", trained_where="collected and trained there (~20 min on 2 loaded cores)")
    parser.add_argument("--backend", choices=("pool", "local", "ray", "gpu"), default="pool",
                        help="where the simulators step (make_world's backend; where the episodes run is --executor): "
                             "pool = physx_cpu worker processes (default), local = one "
                             "physx_cpu env in this process, ray = --workers Ray actors with one physx_cpu env "
                             "each (worldmodels.maniskill.ray_actors; a local Ray cluster, or the one RAY_ADDRESS names), "
                             "gpu = one physx_cuda env with --num-envs rows (needs a GPU and the PhysX GPU library).")
    parser.add_argument("--workers", type=positive_int(), default=None, metavar="W",
                        help="worker processes of the pool backend (default: the CPU cores available), Ray actors of "
                             "the ray backend (default 1).")
    parser.add_argument("--num-envs", type=positive_int(), default=None, metavar="N",
                        help="rows of the GPU env (gpu backend; default 64).")
    parser.set_defaults(_parser=parser)


def world_info() -> dict:
    constants = {k: getattr(ms, k) for k in ("TRAIN_HALF", "OOD_HALF", "ROBOT_INIT_NOISE", "REPOSITION_STEP",
                                             "REPOSITION_MIN_DIST", "HEAVY_CUBE_MASS", "SLIPPERY_FRICTION")}
    return {"name": "maniskill", "env_id": "PickCube-v1", "control_mode": "pd_ee_delta_pos",
            "episode_steps": ms.EPISODE_STEPS, "chunk_len": ms.CHUNK_LEN, "settings": constants,
            "action_noise": 0.0, "version": "maniskill-settings-2"}


def main(args: argparse.Namespace) -> int:
    parser = args._parser
    check_backend_options(parser, args, {"workers": ("pool", "ray"), "num_envs": ("gpu",)})
    prepared = experiment_from_args(parser, args, run="maniskill", profiles=PROFILES, axes=AXES)
    if prepared is None:
        return 0
    exp, out = prepared

    print(f"bench maniskill: profile {exp.profile.name}: {exp.profile.note}", file=sys.stderr)
    sizes = {k: v for k, v in (("num_workers", args.workers), ("num_envs", args.num_envs)) if v is not None}
    base = make_base_world(backend=args.backend, chunk_len=CHUNK_LEN, **sizes)  # else make_world's defaults
    try:
        print(f"bench maniskill: loading (or training) the PickCube policy in {args.policy_cache} ...",
              file=sys.stderr)
        if args.policy_init == "random":
            policy, meta = random_chunk_policy(base.layout.obs_dim, args.policy_seed), {"train": {"data_hash": None}}
            print("bench maniskill: --policy-init random: untrained weights, a plumbing check only", file=sys.stderr)
        else:
            # trained in its own fixed-schedule pool (reproducible data; see load_or_train)
            policy, meta = load_or_train(args.policy_cache, ManiSkillTrainConfig(seed=args.policy_seed), verbose=True)
        exp.world_for_setting = {s: SettingWorld(base, s) for s in exp.settings}.__getitem__
        exp.policy = policy
        exp.world_info = world_info()
        exp.policy_info = {"name": f"maniskill_policy ({args.policy_init})", "seed": args.policy_seed,
                           "fingerprint": pytree_fingerprint(policy), "data_hash": meta["train"]["data_hash"]}
        run_and_report(exp, out, args)
    finally:
        base.close()
    return 0
