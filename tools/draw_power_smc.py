"""Draws the README's picture of chunk-level Power-SMC from one real plan (docs/img/power_smc.png).

One ``psmc.power_smc`` call (Algorithm A1 of paper.md) on the toy world's ``unseen_receptacles``
setting with the BC-trained toy policy (``policies.toy_policy``, trained and cached under
``.cache/policies`` if absent) and the ``clone`` world model; N = 32 particles, P = 10 chunks, the
rest Table A1. Top panel: every particle's chunk as a segment from its parent (grey), the lines
that survive to the end (blue, width by the final weight), the resampling chunks (red), the highest-weight plan
(black; ``select_plan`` draws one by weight). Bottom panel: ESS / N after each chunk against the threshold kappa.

    .venv/bin/python tools/draw_power_smc.py [--out docs/img/power_smc.png] [--seed 0]
"""
from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import psmc  # noqa: E402
from policies.toy_policy import load_or_train_toy_policy  # noqa: E402
from policies.validate import seed_int  # noqa: E402
from worldmodels.clone import clonable  # noqa: E402
from worldmodels.toy import make_world  # noqa: E402


def node_paths(ancestors: np.ndarray) -> np.ndarray:
    """int[N, P + 1]: terminal particle i's node at every chunk boundary (backward genealogy pass).

    Node (b, j) is particle j of the population after chunk b-1's reweighting, before its
    resampling; ``ancestors[m][i]`` is the node (m + 1, .) that post-resampling particle i copies.
    Boundary 0 is the common start state (drawn at the centre)."""
    horizon, num = ancestors.shape
    paths = np.zeros((num, horizon + 1), dtype=float)
    idx = ancestors[horizon - 1].copy()
    for b in range(horizon, 0, -1):
        paths[:, b] = idx
        if b > 1:
            idx = ancestors[b - 2][idx]
    paths[:, 0] = (num - 1) / 2
    return paths


def draw(out, config: psmc.PowerSMCConfig, path: str) -> None:
    ancestors = np.asarray(out.ancestors)
    horizon, num = ancestors.shape
    weights = np.exp(np.asarray(out.log_weights))
    paths = node_paths(ancestors)
    chosen = int(np.argmax(weights))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.2), height_ratios=(3, 1.2), sharex=True)
    for m in range(horizon):  # chunk m: node (m, parent) -> node (m + 1, i), every proposal drawn
        parents = np.full(num, (num - 1) / 2) if m == 0 else ancestors[m - 1]
        for i in range(num):
            top.plot([m, m + 1], [parents[i], i], color="0.85", lw=0.7, zorder=1)
    for i in range(num):
        top.plot(range(horizon + 1), paths[i], color="tab:blue", lw=0.5 + 4 * weights[i], alpha=0.6, zorder=2)
    top.plot(range(horizon + 1), paths[chosen], color="black", lw=1.8, zorder=3, label="highest-weight plan (select_plan draws one by weight)")
    top.scatter(np.full(num, horizon), paths[:, horizon], s=10 + 300 * weights, color="tab:blue", zorder=4,
                label="surviving lines, final weight")
    for m in np.flatnonzero(np.asarray(out.resampled)):
        top.axvline(m + 1, color="tab:red", ls="--", lw=1)
    top.plot([], [], color="tab:red", ls="--", label="systematic resampling (ESS < kappa N, checked every 2 chunks)")
    top.set_ylabel("particle")
    top.set_title(f"Power-SMC, one plan: N={num} imagined chunk rollouts, alpha={float(config.alpha)}")
    top.legend(loc="upper left", fontsize=7, framealpha=0.9)
    ess = np.asarray(out.ess) / num
    bottom.plot(np.arange(1, horizon + 1), ess, marker="o", color="tab:green")
    bottom.axhline(float(config.ess_threshold), color="tab:red", lw=1, ls=":", label="kappa")
    bottom.set_ylim(0, 1.05)
    bottom.set_ylabel("ESS / N")
    bottom.set_xlabel("chunk boundary (a chunk = 8 low-level actions; the exponent ramps 1 -> alpha)")
    bottom.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/img/power_smc.png")
    parser.add_argument("--seed", type=seed_int(), default=0)
    parser.add_argument("--policy-cache", default=".cache/policies")
    args = parser.parse_args(argv)
    policy = load_or_train_toy_policy(args.policy_cache)
    env = clonable(make_world("unseen_receptacles"))
    key = jax.random.PRNGKey(args.seed)
    state = env.reset(jax.random.fold_in(key, 0))
    config = psmc.PowerSMCConfig(num_particles=32)  # Table A1 but N
    out = jax.jit(psmc.power_smc)(jax.random.fold_in(key, 1), policy, env, state, config)
    draw(out, config, args.out)
    print(f"wrote {args.out}: resampled after chunks {np.flatnonzero(np.asarray(out.resampled)) + 1}, "
          f"min ESS/N {float(jnp.min(out.ess)) / 32:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
