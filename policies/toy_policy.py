"""The toy benchmark's base policy: trained once by behaviour cloning, cached on disk, loaded by bench.

    from policies.toy_policy import load_or_train_toy_policy
    policy = load_or_train_toy_policy()          # .cache/policies/toy_bc_<digest>.npz + .json

``python -m policies.toy_policy`` trains (or loads) it and measures closed-loop baseline decoding
(one chunk sampled with ``psmc.sample_chunk`` at temperature 0.6 at each of the 10 boundaries,
executed open loop) in the training setting and in every OOD setting.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import psmc
from policies.bc import TrainConfig, train
from policies.binned import BinnedChunkPolicy
from policies.cache import cached, ensure_cache_dir, load_policy, save_policy
from policies.validate import positive_int, real_in, seed_int
from worldmodels.rollout import unroll
from worldmodels.toy import SETTINGS, make_world

DEFAULT_CACHE_DIR = ".cache/policies"


def cache_stem(cache_dir: str | os.PathLike, config: TrainConfig) -> Path:
    return Path(cache_dir) / f"toy_bc_{config.digest()}"


def load_or_train_toy_policy(cache_dir: str | os.PathLike = DEFAULT_CACHE_DIR, seed: int = 0,
                             config: TrainConfig | None = None, verbose: bool = False) -> BinnedChunkPolicy:
    """The BC-trained toy chunk policy for ``seed`` (or a full ``config``), from the cache when a
    complete entry with the same config exists, else trained (~1 min on a 2-core CPU) and cached."""
    if config is None:
        if not isinstance(seed, int) or isinstance(seed, bool):
            raise ValueError(f"seed: expected an int, got {seed!r}")
        config = TrainConfig(seed=seed)
    config.validate()
    stem = cache_stem(cache_dir, config)
    hit = cached(stem, load_policy, {"config": config.to_json()})
    if hit is not None:
        return hit[0]
    ensure_cache_dir(cache_dir)
    t0 = time.time()
    if verbose:
        print(f"training toy policy {stem.name} ...", file=sys.stderr, flush=True)
    policy, info = train(config)
    info["train_seconds"] = round(time.time() - t0, 1)
    save_policy(stem, policy, {"config": config.to_json(), **info})
    if verbose:
        print(f"trained in {info['train_seconds']} s, final loss {info['final_loss']:.3f}", file=sys.stderr)
    return policy


@jax.jit
def closed_loop_success(key, policy, world, temperature, num_episodes_like):
    """bool[E, episode_steps]: per-step success of baseline decoding, one chunk per boundary.
    ``num_episodes_like`` is any array of leading size E (its shape fixes E)."""
    E = num_episodes_like.shape[0]

    def episode(k):
        k_reset, k_run = jax.random.split(k)

        def act(s, kk):
            k_pol, k_step = jax.random.split(kk)
            return policy.decode(psmc.sample_chunk(k_pol, policy, world.observe(s), temperature)), k_step

        _, out = unroll(world, act, world.reset(k_reset), jax.random.split(k_run, world.num_chunks))
        return out.info["success"].reshape(-1)

    return jax.vmap(episode)(jax.random.split(key, E))


def summarise(success: np.ndarray) -> dict:
    """success_once, success_at_end, actions (until first success; never-successful = horizon)."""
    success = np.asarray(success, bool)
    T = success.shape[1]
    first = np.where(success.any(1), success.argmax(1) + 1, T)
    return {"success_once": float(success.any(1).mean()), "success_at_end": float(success[:, -1].mean()),
            "actions": float(first.mean())}


def evaluate(policy, settings=None, episodes=128, temperature=0.6, seed=1234) -> dict:
    """Closed-loop baseline decoding per setting: {setting: summarise(...)}."""
    out = {}
    for i, name in enumerate(settings or list(SETTINGS)):
        ok = closed_loop_success(jax.random.fold_in(jax.random.PRNGKey(seed), i), policy, make_world(name),
                                 jnp.float32(temperature), jnp.zeros(episodes))
        out[name] = summarise(np.asarray(ok))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m policies.toy_policy",
                                description="Train/load the toy BC policy and measure baseline decoding per setting.")
    p.add_argument("--cache-dir", default=DEFAULT_CACHE_DIR, help="where the .npz/.json policy cache lives")
    p.add_argument("--seed", type=seed_int(), default=0, help="training seed, 0 .. 2**32-1 (default 0)")
    p.add_argument("--episodes", type=positive_int(), default=128, help="closed-loop episodes per setting")
    p.add_argument("--temperature", type=real_in(0.0, math.inf), default=0.6,
                   help="decoding temperature >= 0 (paper: 0.6; 0 is greedy)")
    p.add_argument("--settings", nargs="*", action="extend", choices=list(SETTINGS), default=None, metavar="S",
                   help="settings to evaluate (default: all 16)")
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    a = p.parse_args(argv)
    t0 = time.time()
    policy = load_or_train_toy_policy(a.cache_dir, a.seed, verbose=True)
    print(f"policy ready in {time.time() - t0:.1f} s", flush=True)
    res = evaluate(policy, a.settings, a.episodes, a.temperature)
    print(f"{'setting':26s} success_once success_at_end actions")
    for name, r in res.items():
        print(f"{name:26s} {r['success_once']:12.3f} {r['success_at_end']:14.3f} {r['actions']:7.1f}")
    ood = [r for n, r in res.items() if n != "training"]
    if ood:
        print(f"{'OOD mean (per setting)':26s} {np.mean([r['success_once'] for r in ood]):12.3f} "
              f"{np.mean([r['success_at_end'] for r in ood]):14.3f} {np.mean([r['actions'] for r in ood]):7.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
