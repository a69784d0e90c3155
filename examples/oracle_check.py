"""Power-SMC against exact enumeration on random tabular worlds: measured TV and evidence error.

    .venv/bin/python examples/oracle_check.py [--runs 128] [--particles 512] [--limit K]

For each problem and configuration it prints the total-variation distance between the selected-plan
law of Power-SMC (Rao-Blackwellised over the terminal weights of ``runs`` independent runs) and the
exact target of ``psmc.exact``, the TV of low-temperature decoding at T = 1/alpha for contrast, and
the relative error of the mean of exp(log_evidence) against the exact Z in standard errors. The problems
are the oracle tests' (tests/helpers/tabular_problems.py), so it runs from a clone of the repository.
"""
import argparse
import itertools
import pathlib
import sys

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # the repository root: tests.helpers
import psmc  # noqa: E402
from psmc import exact  # noqa: E402
from tests.helpers.tabular_problems import random_problem  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=128)
    parser.add_argument("--particles", type=int, default=512)
    parser.add_argument("--limit", type=int, default=None, help="only the first K of the 24 configurations")
    args = parser.parse_args(argv)
    print("| problem (S,J,B,P) | target | alpha | ramp | kappa | D | TV(SMC, exact) | TV(LT 1/alpha, exact) | Z error (SE) |")
    print("|---|---|---|---|---|---|---|---|---|")
    shapes = [(3, 1, 2, 3), (2, 2, 2, 3), (3, 1, 3, 2)]
    grid = itertools.product(shapes, ["policy", "full"], [2.5, 4.0], [0, 2])
    for seed, (shape, target, alpha, ramp) in enumerate(itertools.islice(grid, args.limit)):
        s, j, b, horizon = shape
        problem = random_problem(seed, s, j, b)
        config = psmc.PowerSMCConfig(num_particles=args.particles, horizon=horizon, alpha=alpha, ess_threshold=0.5,
                                     ramp_chunks=ramp, resample_every=1 + seed % 2, target=target)
        keys = jax.random.split(jax.random.PRNGKey(seed), args.runs)
        out = jax.jit(jax.vmap(lambda k: psmc.power_smc(k, problem.policy, problem.world, problem.state0, config)))(keys)
        log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, target)
        hist = exact.weighted_plan_histogram(np.asarray(out.tokens), np.asarray(out.log_weights), b)
        log_lt = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 1 / alpha)
        z = np.exp(np.asarray(out.log_evidence, np.float64))
        z_err = (z.mean() - np.exp(log_z)) / (z.std() / np.sqrt(len(z)))
        print(f"| {shape} | {target} | {alpha} | {ramp} | 0.5 | {config.resample_every} | "
              f"{exact.total_variation(log_p, hist):.4f} | {exact.total_variation(log_p, log_lt, q_is_log=True):.4f} | "
              f"{z_err:+.2f} |")


if __name__ == "__main__":
    main()
