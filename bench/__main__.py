"""``python -m bench``: the benchmark runs, one subcommand each (``python -m bench --help`` lists them).

Plug-in convention for a run NAME (e.g. ``toy``, ``maniskill``, ``perf``):

- it lives in the module ``bench/NAME.py`` and is listed in ``RUNS`` below with a one-line help
  (the only line to add here);
- the module exposes
      ``add_arguments(parser: argparse.ArgumentParser) -> None``  adds its options to its subparser
      ``main(args: argparse.Namespace) -> int | None``           runs it; returns the exit status
  and optionally ``DESCRIPTION: str`` (shown above the options by ``python -m bench NAME --help``);
- its options are parsed with ``parse_intermixed_args`` (positionals may follow options, as in
  ``bench compare A --across psmc B``; argparse then refuses ``nargs=argparse.REMAINDER``);
- the module is imported only when NAME is selected, so ``python -m bench --help`` and every other
  run never import its dependencies (torch, ManiSkill, ...);
- closed-loop runs reuse ``bench.options.add_run_options`` / ``experiment_from_args`` (the same
  --profile/--methods/--settings/--episodes/--out/--resume/... as ``toy``), ``bench.experiment.run_and_report``
  (the resumable run folder, the episodes, the report) and ``bench.profiles.Profile``;
- bad input: call ``parser.error`` (exit 2) for a bad option; raise ``bench.store.RunFolderError``
  for an unusable --out folder (printed as ``error: ...`` with exit 2, no traceback; so is
  ``policies.validate.CacheFolderError``, a cache folder that cannot be made, a Ray address where no
  cluster answers, and ``worldmodels.ray_cluster.ClusterTooSmallError``, a cluster too small for the run).
"""
from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

from bench.store import RunFolderError
from policies.validate import CacheFolderError
from worldmodels.ray_cluster import ClusterTooSmallError

# name -> (module, one-line help)
RUNS = {
    "toy": ("bench.toy", "closed-loop OOD benchmark on the analytic toy pick-and-place world "
                         "(16 settings, 5 methods; paper.md Tables A2-A5)"),
    "maniskill": ("bench.maniskill", "closed-loop benchmark on ManiSkill3 PickCube (training + execution axis)"),
    "metaworld": ("bench.metaworld", "closed-loop benchmark on Meta-World v3 tasks (MuJoCo, an exact clone; "
                                     "training, execution and dynamics axes)"),
    "compare": ("bench.compare", "finished runs side by side (world models, replan intervals) with paired "
                                 "differences to the baseline, from their summary.json"),
    "sweep": ("bench.sweep", "Power-SMC compute-quality sweep over alpha, N, P, kappa on the toy world vs decoding "
                             "T=0.6 (one compile per shape; plots + table with paired intervals)"),
    "perf": ("bench.perf", "planner performance: propagation limit, other implementations, scaling "
                           "(paper.md Appendix I)"),
}


def _selected(argv: list[str]) -> str | None:
    """The subcommand named in argv (the first argument that is not an option), if any."""
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg
    return None


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, ModuleType | None, argparse.ArgumentParser | None]:
    """The top parser, the module of the run selected in argv and its subparser (None, None without one; the
    other runs get a stub, so their modules are not imported)."""
    parser = argparse.ArgumentParser(
        prog="python -m bench",
        description="psmc benchmark runs. `python -m bench RUN --help` explains each run's options.",
    )
    sub = parser.add_subparsers(dest="run", metavar="RUN", title="runs")
    selected = _selected(argv)
    module = subparser = None
    for name, (module_name, help_text) in RUNS.items():
        if name == selected:
            module = importlib.import_module(module_name)
            subparser = sub.add_parser(name, help=help_text, description=getattr(module, "DESCRIPTION", help_text),
                                       formatter_class=argparse.RawDescriptionHelpFormatter)
            module.add_arguments(subparser)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser, module, subparser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, module, subparser = build_parser(argv)
    if subparser is None:  # no run selected: the top parser answers -h and refuses an unknown run (both exit);
        # with neither, the help and exit status 2
        parser.parse_args(argv)
        parser.print_help()
        return 2
    run = _selected(argv)
    at = argv.index(run)
    parser.parse_args(argv[:at])  # the options before the run's name (-h)
    # a run's own options are parsed intermixed, so positionals may follow an option (``bench compare A --across
    # psmc B``: plain argparse stops the folders at ``--across`` and refuses B)
    args = subparser.parse_intermixed_args(argv[at + 1:], argparse.Namespace(run=run))
    try:
        status = module.main(args)
    # a run folder it must not touch, a cache folder it cannot make (before any training), a cluster that is not
    # there or too small for what was asked
    except (RunFolderError, CacheFolderError, ConnectionError, ClusterTooSmallError) as err:
        print(f"python -m bench {run}: error: {err}", file=sys.stderr)
        return 2
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
