"""The ManiSkill base policy: the toy benchmark's binned MLP chunk head, BC-trained on PickCube expert
demonstrations (training setting only), cached on disk (.npz + JSON).

Reuses ``policies.mlp`` (the head), ``policies.binned`` (the policy class and OpenVLA-OFT style
tokenisation: 256 bins, per-dimension bounds, here ``minmax`` by default so the expert's large
corrections stay representable), ``policies.bc`` (the standardised-head fit shared with the Meta-World
policy) and ``policies.cache`` (the .npz +
JSON cache). What is ManiSkill-specific lives here: the dataset (closed-loop demonstrations of
:mod:`policies.maniskill_expert` through the bridge, DART kicks every ``noise_every`` steps, examples
kept only where the 8 labels are the expert's exact chunk plan), DAgger rounds
(:mod:`policies.maniskill_dagger`: the learner drives at T = 0.6, the expert's plan labels each chunk
boundary, then a refit on everything), fine features tanh(x / 0.05) of the relative positions, and the
observation standardisation, folded into the first layer after training
so the result is a plain ``BinnedChunkPolicy`` (``w1' = w1 / std``, ``b1' = b1 - (mean / std) @ w1``
on the first D rows). Strength and cost: docs/maniskill.md.

``python -m policies.maniskill_policy`` trains (or loads) it and prints its training info.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from policies import mlp
from policies.binned import BinnedChunkPolicy, make_policy
from policies.bc import HeadFitConfig, action_bounds, fit_standardised_head
from policies.cache import cached, ensure_cache_dir, json_digest, load_or_train_command, load_policy, save_policy
from policies.maniskill_dagger import dagger_examples
from policies.maniskill_expert import PickCubeExpertConfig, chunk_examples, collect_demonstrations
from policies.validate import check_fields

TRAINING_VERSION = "maniskill-pickcube-bc-3"
BOUNDS = ("minmax", "q01q99")
DEFAULT_CACHE_DIR = ".cache/policies"


@dataclasses.dataclass(frozen=True)
class ManiSkillTrainConfig(HeadFitConfig):
    """Everything that determines the trained PickCube policy (JSON; its digest is the cache key)."""

    seed: int = 0
    num_episodes: int = 320
    episode_steps: int = 80
    expert_noise: float = 0.4    # DART kick std on the executed (dx, dy, dz), action units
    noise_every: int = 16        # one kick every 16 steps (random phase per episode); 1 = every step
    plan_labels: bool = True     # keep only examples whose labels are the expert's exact chunk plan
    chunk_len: int = 8
    dagger_rounds: int = 2       # DAgger rounds after the BC fit (policies.maniskill_dagger); 0 = BC only
    dagger_episodes: int = 320   # learner episodes per round, one expert-labelled example per chunk boundary
    dagger_temperature: float = 0.6  # the learner samples at the benchmark's baseline temperature
    steps: int = 8000            # AdamW steps of every fit (each round refits from scratch on all examples)
    bounds: str = "minmax"       # action normalisation bounds: "minmax" (every expert action) | "q01q99"
    fine_features: bool = True   # also feed tanh(x / 0.05) of the relative positions FINE_INDEX
    collect_workers: int = 2     # simulator processes for demonstrations and DAgger, one fixed slice each (below)
    env_id: str = "PickCube-v1"
    control_mode: str = "pd_ee_delta_pos"
    version: str = TRAINING_VERSION

    def validate(self) -> "ManiSkillTrainConfig":
        self.check_head_fit()
        check_fields(self, positive_ints=("num_episodes", "episode_steps", "chunk_len", "noise_every", "dagger_episodes",
                                          "collect_workers"),
                     nonnegative_ints=("dagger_rounds",), seeds=("seed",),
                     nonnegative_numbers=("expert_noise", "dagger_temperature"), bools=("plan_labels", "fine_features"))
        if self.episode_steps < self.chunk_len:
            raise ValueError(f"episode_steps ({self.episode_steps}) must be >= chunk_len ({self.chunk_len})")
        if self.plan_labels and self.noise_every < self.chunk_len and self.expert_noise > 0:
            raise ValueError(f"plan_labels: needs noise_every ({self.noise_every}) >= chunk_len ({self.chunk_len}), "
                             f"else no chunk window is free of noise")
        if self.bounds not in BOUNDS:
            raise ValueError(f"bounds: expected one of {BOUNDS}, got {self.bounds!r}")
        return self

    def digest(self) -> str:
        return json_digest(dataclasses.asdict(self))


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
    obs, act, succ, kicked = collect_demonstrations(
        world1, key, config.num_episodes, config.episode_steps,
        PickCubeExpertConfig(noise=config.expert_noise, noise_every=config.noise_every), batch=64)
    x, chunks = chunk_examples(obs, act, config.chunk_len, kicked if config.plan_labels else None)
    stats = {"expert_success_once": float(succ.any(1).mean()),
             "expert_success_at_end": float(succ[:, -1].mean()),
             "num_episodes": int(obs.shape[0]), "num_kicks": int(kicked.sum())}
    return x.astype(np.float32), chunks.astype(np.float32), stats


FINE_INDEX = tuple(range(36, 42))  # tcp_to_obj, obj_to_goal: also fed as tanh(x / 0.05) (mm-scale offsets)


def train(config: ManiSkillTrainConfig, obs: np.ndarray, chunks: np.ndarray):
    """BC (``policies.bc.fit_standardised_head``) -> (BinnedChunkPolicy, info): the network sees the
    standardised observation (and, with ``fine_features``, tanh(x / 0.05) of the raw relative positions
    ``FINE_INDEX``); the standardisation is folded into the first layer."""
    config.validate()
    low, high = action_bounds(chunks, config.bounds)
    return fit_standardised_head(config, obs, chunks, low, high, FINE_INDEX if config.fine_features else ())


def cache_stem(cache_dir, config: ManiSkillTrainConfig) -> Path:
    return Path(cache_dir) / f"maniskill_pickcube_{config.digest()}"


def load_or_train(cache_dir=DEFAULT_CACHE_DIR, config: ManiSkillTrainConfig = ManiSkillTrainConfig(),
                  world1=None, verbose: bool = False):
    """The cached policy for ``config`` if present, else collect demonstrations, train and cache it.

    ``world1``: a chunk_len=1 training-setting world to collect with. None (what the benchmark uses):
    a pool of ``config.collect_workers`` processes in which every batch is cut into one contiguous
    slice per worker (``slices_per_worker=1``), so each row is simulated by the same worker after the
    same rows every time. That fixed schedule is what makes the data a function of the seed: on the
    CPU backend the outcome of a step at finger-cube contact also depends on what the env simulated
    before the restore (docs/maniskill.md, "Determinism"), and the default dynamic schedule hands rows
    to whichever worker is idle. Returns (BinnedChunkPolicy, meta dict).
    """
    config.validate()
    stem = cache_stem(cache_dir, config)
    hit = cached(stem, load_policy, {"config": dataclasses.asdict(config)})
    if hit is not None:
        return hit
    ensure_cache_dir(cache_dir)
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if verbose else (lambda s: None)
    own = world1 is None
    if own:
        from worldmodels.maniskill.settings import SettingWorld, make_base_world

        world1 = SettingWorld(make_base_world(config.env_id, config.control_mode, backend="pool",
                                              num_workers=config.collect_workers, slices_per_worker=1,
                                              chunk_len=1), "training")
    try:
        t0 = time.perf_counter()
        log(f"maniskill policy: collecting {config.num_episodes} expert episodes ...")
        obs, chunks, stats = make_dataset(config, world1)
        t1 = time.perf_counter()
        log(f"maniskill policy: {obs.shape[0]} examples in {t1 - t0:.0f}s; expert {stats}; training ...")
        policy, info = train(config, obs, chunks)
        t2 = time.perf_counter()
        rounds = []
        for r in range(config.dagger_rounds):
            log(f"maniskill policy: DAgger round {r + 1}/{config.dagger_rounds} ({config.dagger_episodes} episodes) ...")
            t3 = time.perf_counter()
            key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 100 + r)
            x, c = dagger_examples(world1, policy, key, config.dagger_episodes, config.episode_steps,
                                   config.chunk_len, config.dagger_temperature)
            obs, chunks = np.concatenate([obs, x]), np.concatenate([chunks, c])
            t4 = time.perf_counter()
            policy, info = train(config, obs, chunks)
            t2 = time.perf_counter()
            rounds.append({"examples": int(x.shape[0]), "rollout_seconds": round(t4 - t3, 1),
                           "train_seconds": round(t2 - t4, 1), "final_loss": info["final_loss"]})
    finally:
        if own:
            world1.base.close()
    meta = {"config": dataclasses.asdict(config), "expert": stats, "train": info, "dagger": rounds,
            "demo_seconds": round(t1 - t0, 1), "train_seconds": round(t2 - t1, 1),  # fits + DAgger rollouts
            "total_seconds": round(t2 - t0, 1)}
    save_policy(stem, policy, meta)
    log(f"maniskill policy: trained in {t2 - t1:.0f}s after the demonstrations (loss {info['initial_loss']:.1f} -> "
        f"{info['final_loss']:.1f}); cached at {stem}.npz/.json")
    return policy, meta


if __name__ == "__main__":
    sys.exit(load_or_train_command("python -m policies.maniskill_policy", "ManiSkill PickCube policy", load_or_train,
                                   ManiSkillTrainConfig, DEFAULT_CACHE_DIR))
