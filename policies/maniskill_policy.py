"""The ManiSkill base policy: the toy benchmark's binned MLP chunk head, BC-trained on PickCube expert
demonstrations (training setting only), cached on disk (.npz + JSON).

Reuses ``policies.mlp`` (the head), ``policies.binned`` (the policy class and OpenVLA-OFT style
tokenisation: 256 bins, q01/q99 action bounds) and ``policies.cache`` (the .npz + JSON cache).
What is ManiSkill-specific lives here: the dataset (closed-loop
demonstrations of :mod:`policies.maniskill_expert` through the bridge) and the observation
standardisation, folded into the first layer after training so the result is a plain
``BinnedChunkPolicy`` (``w1' = w1 / std``, ``b1' = b1 - (mean / std) @ w1``).

``python -m policies.maniskill_policy`` trains (or loads) it and prints its training info.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from policies import mlp
from policies.binned import BinnedChunkPolicy, actions_to_tokens, make_policy
from policies.bc import cross_entropy, data_hash
from policies.cache import load_policy, save_policy
from policies.maniskill_expert import ExpertConfig, chunk_examples, collect_demonstrations

TRAINING_VERSION = "maniskill-pickcube-bc-1"
DEFAULT_CACHE_DIR = ".cache/policies"


@dataclasses.dataclass(frozen=True)
class ManiSkillTrainConfig:
    """Everything that determines the trained PickCube policy (JSON; its digest is the cache key)."""

    seed: int = 0
    num_episodes: int = 192
    episode_steps: int = 80
    expert_noise: float = 0.1
    chunk_len: int = 8
    steps: int = 4000
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    hidden: int = 256
    slot_embed: int = 32
    num_bins: int = 256
    env_id: str = "PickCube-v1"
    control_mode: str = "pd_ee_delta_pos"
    version: str = TRAINING_VERSION

    def validate(self) -> "ManiSkillTrainConfig":
        for field in ("num_episodes", "episode_steps", "chunk_len", "steps", "batch_size", "hidden",
                      "slot_embed", "num_bins"):
            v = getattr(self, field)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{field}: expected a positive int, got {v!r}")
        if self.episode_steps < self.chunk_len:
            raise ValueError(f"episode_steps ({self.episode_steps}) must be >= chunk_len ({self.chunk_len})")
        for field in ("learning_rate", "weight_decay", "expert_noise"):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"{field}: expected a finite number >= 0, got {v!r}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate: expected > 0, got {self.learning_rate!r}")
        return self

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(dataclasses.asdict(self), sort_keys=True).encode()).hexdigest()[:16]


# ---- thin adapters over the toy helper's policy code (its constructor and cache format evolve) ----

def random_chunk_policy(obs_dim: int, seed: int, hidden: int = 256, slot_embed: int = 32, chunk_len: int = 8,
                        action_dim: int = 4, num_bins: int = 256) -> BinnedChunkPolicy:
    """The same head with random weights (tests and plumbing checks), actions in [-1, 1]."""
    cfg = mlp.MLPConfig(obs_dim=obs_dim, hidden=hidden, slot_embed=slot_embed, chunk_len=chunk_len,
                        action_dim=action_dim, num_bins=num_bins)
    return make_policy(mlp.init(jax.random.PRNGKey(seed), cfg), -jnp.ones(action_dim), jnp.ones(action_dim))


def make_dataset(config: ManiSkillTrainConfig, world1):
    """Expert demonstrations on the training setting of ``world1`` (chunk_len 1).

    Returns obs float32[S, D], chunks float32[S, K, 4], and expert statistics.
    """
    key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 1)
    obs, act, succ = collect_demonstrations(world1, key, config.num_episodes, config.episode_steps,
                                            ExpertConfig(noise=config.expert_noise))
    x, chunks = chunk_examples(obs, act, config.chunk_len)
    stats = {"expert_success_once": float(succ.any(1).mean()),
             "expert_success_at_end": float(succ[:, -1].mean()),
             "num_episodes": int(obs.shape[0])}
    return x.astype(np.float32), chunks.astype(np.float32), stats


def fold_standardisation(params: dict, mean: np.ndarray, std: np.ndarray) -> dict:
    """Parameters that take raw observations: ``mlp.apply(folded, x) == mlp.apply(params, (x - mean) / std)``."""
    w1 = params["w1"] / std[:, None]
    b1 = params["b1"] - (mean / std) @ params["w1"]
    return dict(params, w1=w1, b1=b1)


def train(config: ManiSkillTrainConfig, obs: np.ndarray, chunks: np.ndarray):
    """BC (per-slot cross-entropy, optax adamw, cosine schedule) -> (BinnedChunkPolicy, info)."""
    config.validate()
    flat = chunks.reshape(-1, chunks.shape[-1])
    low = np.quantile(flat, 0.01, axis=0).astype(np.float32)
    high = np.quantile(flat, 0.99, axis=0).astype(np.float32)
    high = np.where(high - low < 1e-6, low + 1.0, high)  # a constant dimension still gets a range
    tokens = np.asarray(actions_to_tokens(jnp.asarray(chunks), jnp.asarray(low), jnp.asarray(high), config.num_bins))
    mean = obs.mean(0)
    std = np.maximum(obs.std(0), 1e-3)
    x = jnp.asarray((obs - mean) / std, jnp.float32)
    t = jnp.asarray(tokens)
    num = x.shape[0]
    head = mlp.MLPConfig(obs_dim=int(obs.shape[1]), hidden=config.hidden, slot_embed=config.slot_embed,
                         chunk_len=config.chunk_len, action_dim=int(low.shape[0]), num_bins=config.num_bins)
    key = jax.random.PRNGKey(config.seed)
    params = mlp.init(jax.random.fold_in(key, 2), head)
    opt = optax.adamw(optax.cosine_decay_schedule(config.learning_rate, config.steps),
                      weight_decay=config.weight_decay)
    batch = min(config.batch_size, num)

    @jax.jit
    def run(params, key):
        def body(carry, k):
            p, s = carry
            idx = jax.random.randint(k, (batch,), 0, num)
            loss, grads = jax.value_and_grad(cross_entropy)(p, x[idx], t[idx])
            upd, s = opt.update(grads, s, p)
            return (optax.apply_updates(p, upd), s), loss

        (p, _), losses = jax.lax.scan(body, (params, opt.init(params)), jax.random.split(key, config.steps))
        return p, losses

    params, losses = run(params, jax.random.fold_in(key, 3))
    losses = np.asarray(losses)
    params = fold_standardisation(params, jnp.asarray(mean), jnp.asarray(std))
    policy = make_policy(params, low, high)
    info = {"data_hash": data_hash(obs, tokens), "num_examples": int(num),
            "initial_loss": float(losses[:10].mean()), "final_loss": float(losses[-100:].mean())}
    return policy, info


def cache_stem(cache_dir, config: ManiSkillTrainConfig) -> Path:
    return Path(cache_dir) / f"maniskill_pickcube_{config.digest()}"


def load_or_train(cache_dir=DEFAULT_CACHE_DIR, config: ManiSkillTrainConfig = ManiSkillTrainConfig(),
                  world1=None, num_workers: int | None = None, verbose: bool = False):
    """The cached policy for ``config`` if present, else collect demonstrations, train and cache it.

    ``world1``: a chunk_len=1 training-setting world to collect demonstrations with (built with a
    worker pool if None). Returns (BinnedChunkPolicy, meta dict).
    """
    config.validate()
    stem = cache_stem(cache_dir, config)
    try:
        policy, meta = load_policy(stem)
        if meta.get("config") == dataclasses.asdict(config):
            return policy, meta
    except FileNotFoundError:
        pass
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if verbose else (lambda s: None)
    own = world1 is None
    if own:
        from worldmodels.maniskill_settings import SettingWorld, make_base_world

        world1 = SettingWorld(make_base_world(config.env_id, config.control_mode, backend="pool",
                                              num_workers=num_workers, chunk_len=1), "training")
    try:
        t0 = time.perf_counter()
        log(f"maniskill policy: collecting {config.num_episodes} expert episodes ...")
        obs, chunks, stats = make_dataset(config, world1)
        t1 = time.perf_counter()
        log(f"maniskill policy: {obs.shape[0]} examples in {t1 - t0:.0f}s; expert {stats}; training ...")
        policy, info = train(config, obs, chunks)
        t2 = time.perf_counter()
    finally:
        if own:
            world1.base.close()
    meta = {"config": dataclasses.asdict(config), "expert": stats, "train": info,
            "demo_seconds": round(t1 - t0, 1), "train_seconds": round(t2 - t1, 1)}
    save_policy(stem, policy, meta)
    log(f"maniskill policy: trained in {t2 - t1:.0f}s (loss {info['initial_loss']:.1f} -> "
        f"{info['final_loss']:.1f}); cached at {stem}.npz/.json")
    return policy, meta


if __name__ == "__main__":
    _, meta = load_or_train(os.environ.get("PSMC_POLICY_CACHE", DEFAULT_CACHE_DIR), verbose=True)
    print(json.dumps(meta, indent=1))
