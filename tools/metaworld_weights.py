"""Do Power-SMC's weights favour the futures that succeed? ``python tools/metaworld_weights.py``.

In the exact clone (``--world-model clone``) an imagined plan is the real one, so each of Power-SMC's
particles carries a true outcome: whether Meta-World's success flag fired during its P chunks. This
tool plans the first plan of benchmark episodes exactly as ``python -m bench metaworld`` does (the
same reset, the same keys, Table A1's psmc) in a world wrapped to carry that flag in its state
(``SuccessFlagged``: the flag rides through resampling with its particle), and prints per setting:

- ``selected``: the flag of the plan ``psmc.select_plan`` picks (what the benchmark executed; it equals
  the psmc episode's success within its first P chunks in the run folder, checked with ``--run``);
- ``weighted``: sum_n w_n flag_n over the terminal population, the expectation of ``selected`` under the
  target pi^alpha (paper.md eq. 3, the weights of Algorithm A1);
- ``proposal`` / ``reweighted`` (``kappa = 0``: no resampling): the same plans as N independent
  rollouts of the ramped proposal (paper.md A.4), unweighted, and importance-weighted to pi^alpha.
  ``reweighted < proposal`` means the policy's likelihood of a future prefers the failing ones; both
  again over the episodes where the N plans disagree (some succeed, some fail), the only episodes
  where a planner's choice can matter.

Episode means over ``--episodes`` episodes, with the baseline's (decoding, T = 0.6) success within the
same P chunks from ``--run`` where it holds them. A diagnostic, not a benchmark: it draws no table.
"""
from __future__ import annotations

import argparse
import json
import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import psmc
from policies.validate import positive_int, seed_int


class SuccessFlagged(NamedTuple):
    """``world`` with a success-so-far flag in its state: state = (inner state, bool[])."""

    world: Any

    def observe(self, state):
        return self.world.observe(state[0])

    def step(self, state, actions, key):
        inner, info = self.world.step(state[0], actions, key)
        return (inner, state[1] | jnp.any(info["success"])), info


@jax.jit
def _first_plan(key, policy, world, state0, config):
    """(selected flag, weighted flag, flags bool[N], weights float[N]) of one psmc plan, keyed as
    ``bench.methods._psmc_plan``."""
    k_smc, k_select = jax.random.split(key)
    out = psmc.power_smc(k_smc, policy, world, (state0, jnp.asarray(False)), config)
    flags = out.final_states[1]
    w = jnp.exp(out.log_weights)
    chosen = jnp.all(out.tokens == psmc.select_plan(k_select, out)[None], axis=(1, 2))
    return jnp.any(flags & chosen), jnp.sum(w * flags), flags, w


def _episode_success(run: str | None, setting: str, method: str, episode: int, steps: int):
    path = run and os.path.join(run, "episodes", setting, method, f"{episode:05d}.json")
    if not path or not os.path.isfile(path):
        return None
    with open(path) as f:
        return bool(any(json.load(f)["success"][:steps]))


def main() -> None:
    from bench.metaworld import WorldForSetting, close_worlds
    from bench.runner import _reset, episode_keys, episode_shape
    from policies.metaworld_policy import MetaWorldTrainConfig, load_or_train
    from worldmodels.clone import clonable

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settings", nargs="+", default=["push-v3.slippery_object", "push-v3.training"])
    ap.add_argument("--episodes", type=positive_int(), default=32)
    ap.add_argument("--seed", type=seed_int(), default=0, help="the benchmark run's seed (episode keys)")
    ap.add_argument("--run", default=None, help="a clone run folder with baseline and psmc episodes to compare")
    ap.add_argument("--policy-cache", default=".cache/policies")
    args = ap.parse_args()
    config = MetaWorldTrainConfig()
    policy, _ = load_or_train(args.policy_cache, config, verbose=True)
    worlds = WorldForSetting(config.tasks, "pool", 2)
    table = psmc.PowerSMCConfig()  # Table A1
    independent = psmc.PowerSMCConfig(ess_threshold=0.0)
    try:
        for setting in args.settings:
            env = clonable(worlds(setting))
            steps, _, chunks = episode_shape(env, None, None)
            plan_steps = table.horizon * env.chunk_len
            rows = []
            for e in range(args.episodes):
                keys = episode_keys(args.seed, setting, e, chunks)
                s0 = _reset(env, keys.reset)
                world = SuccessFlagged(env)
                selected, weighted, _, _ = _first_plan(keys.plan[0], policy, world, s0, table)
                _, _, flags, w = _first_plan(keys.plan[0], policy, world, s0, independent)
                rows.append((float(selected), float(weighted), float(np.mean(flags)), float(np.sum(w * flags)),
                             _episode_success(args.run, setting, "psmc", e, plan_steps),
                             _episode_success(args.run, setting, "baseline", e, plan_steps)))
            r = np.array([[np.nan if v is None else v for v in row] for row in rows], float)
            agree = [bool(a == b) for a, b in zip(r[:, 0], r[:, 4]) if not np.isnan(b)]
            mixed = (r[:, 2] > 0) & (r[:, 2] < 1)
            print(f"{setting} ({args.episodes} episodes, first {plan_steps} steps, clone): selected {r[:, 0].mean():.3f}"
                  f", weighted {r[:, 1].mean():.3f}; kappa=0: proposal {r[:, 2].mean():.3f}, reweighted "
                  f"{r[:, 3].mean():.3f}; baseline (run) {np.nanmean(r[:, 5]) if agree else float('nan'):.3f}; "
                  f"selected = the run's psmc episode in {sum(agree)} of {len(agree)}; episodes whose kappa=0 "
                  f"plans disagree: {int(mixed.sum())} (proposal {r[mixed, 2].mean() if mixed.any() else float('nan'):.3f}"
                  f", reweighted {r[mixed, 3].mean() if mixed.any() else float('nan'):.3f})", flush=True)
    finally:
        close_worlds()


if __name__ == "__main__":
    main()
