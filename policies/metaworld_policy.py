"""The Meta-World base policy: ONE multi-task chunk policy (the task as its instruction, a one-hot),
the binned MLP chunk head (``policies.binned``, 256 bins), behaviour cloning from Meta-World's scripted
experts (``metaworld.policies``) plus DAgger rounds, cached as .npz + JSON (``policies.cache``).

Input: the world's observation float32[39] followed by the task one-hot float32[T] (what
``MetaWorldWorld(instruction=...)`` observes). :class:`MetaWorldChunkPolicy` adds fixed features
(hand-to-object, object-to-goal and hand-to-goal offsets, also fed as tanh(x / 0.05) fine features)
and calls a plain ``BinnedChunkPolicy`` on them; the observation standardisation is folded into its
first layer after training (``policies.bc.fit_standardised_head``).

Data (training setting only, each task's MT1 training distribution):
* demonstrations: the expert drives with DART noise N(0, ``expert_noise``^2) on every executed action;
  every step t gives one example (obs_t, the clean expert's K-step plan from s_t), the plan computed
  by rolling the expert K clean steps from an exact copy of s_t (the bridge restores bit for bit);
* DAgger (Ross et al., 2011): the learner samples at T = 0.6 and drives; every chunk boundary is
  labelled with the expert's K-step plan from there; refit on everything after each round.

``python -m policies.metaworld_policy`` trains (or loads) it and prints its training info.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psmc.decoding import sample_chunk
from policies import mlp
from policies.bc import HeadFitConfig, action_bounds, fit_standardised_head
from policies.binned import BinnedChunkPolicy, make_policy
from policies.cache import cached, ensure_cache_dir, json_digest, load_or_train_command, load_policy, save_policy
from policies.validate import check_fields

TRAINING_VERSION = "metaworld-mt-bc-dagger-1"
DEFAULT_TASKS = ("pick-place-v3", "push-v3", "drawer-open-v3")
DEFAULT_CACHE_DIR = ".cache/policies"
OBS_DIM = 39
FEATURE_DIM = OBS_DIM + 9  # obs, hand->object, object->goal, hand->goal


def features(obs: jax.Array, num_tasks: int) -> jax.Array:
    """float32[..., 48 + T] policy features of float32[..., 39 + T] (observation, task one-hot)."""
    o, onehot = obs[..., :OBS_DIM], obs[..., OBS_DIM:OBS_DIM + num_tasks]
    hand, obj, goal = o[..., 0:3], o[..., 4:7], o[..., 36:39]
    return jnp.concatenate([o, obj - hand, goal - obj, goal - hand, onehot], axis=-1)


FINE_INDEX = tuple(range(OBS_DIM, OBS_DIM + 9))  # the offsets, also as tanh(x / 0.05)


class MetaWorldChunkPolicy(NamedTuple):
    """A ChunkPolicy over obs float32[39 + T] (observation, task one-hot): fixed features, then the
    binned head ``inner`` (J = K * 4 slots x 256 bins)."""

    inner: BinnedChunkPolicy
    num_tasks: int = 3

    def logits(self, obs):
        obs = jnp.asarray(obs, jnp.float32)
        if obs.shape != (OBS_DIM + self.num_tasks,):
            raise ValueError(f"obs: expected shape ({OBS_DIM + self.num_tasks},) (observation + task one-hot), "
                             f"got {obs.shape}")
        return self.inner.logits(features(obs, self.num_tasks))

    def decode(self, tokens):
        return self.inner.decode(tokens)


jax.tree_util.register_pytree_node(
    MetaWorldChunkPolicy, lambda p: ((p.inner,), p.num_tasks),
    lambda n, ch: MetaWorldChunkPolicy(ch[0], n))


def task_onehot(task: str, tasks) -> np.ndarray:
    tasks = tuple(tasks)
    if task not in tasks:
        raise ValueError(f"task: {task!r} is not one of the policy's tasks {tasks}")
    return np.eye(len(tasks), dtype=np.float32)[tasks.index(task)]


@dataclasses.dataclass(frozen=True)
class MetaWorldTrainConfig(HeadFitConfig):
    """Everything that determines the trained policy (JSON; its digest is the cache key). The fit fields
    (``steps``: AdamW steps of every fit, each refitting from scratch on all examples; batch, widths, bins)
    are ``HeadFitConfig``'s, with its defaults."""

    tasks: tuple = DEFAULT_TASKS
    seed: int = 0
    demo_episodes: int = 48        # per task
    expert_noise: float = 0.3      # DART noise std on every executed demonstration action
    dagger_rounds: int = 1
    dagger_episodes: int = 32      # per task and round
    dagger_temperature: float = 0.6
    chunk_len: int = 8
    workers: int = 2
    version: str = TRAINING_VERSION

    def validate(self) -> "MetaWorldTrainConfig":
        self.check_head_fit()
        check_fields(self, positive_ints=("demo_episodes", "dagger_episodes", "chunk_len", "workers"),
                     nonnegative_ints=("dagger_rounds",), seeds=("seed",))
        if not self.tasks or len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"tasks: expected distinct task names, got {self.tasks!r}")
        return self

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["tasks"] = list(self.tasks)
        return d

    def digest(self) -> str:
        return json_digest(self.to_json())


def random_chunk_policy(num_tasks: int, seed: int, chunk_len: int = 8, hidden: int = 64) -> MetaWorldChunkPolicy:
    """The same head with random weights (plumbing checks), actions in [-1, 1]."""
    cfg = mlp.MLPConfig(obs_dim=FEATURE_DIM + num_tasks + len(FINE_INDEX), hidden=hidden, slot_embed=16, chunk_len=chunk_len,
                        action_dim=4, num_bins=256)
    inner = make_policy(mlp.init(jax.random.PRNGKey(seed), cfg), -jnp.ones(4), jnp.ones(4), FINE_INDEX)
    return MetaWorldChunkPolicy(inner, num_tasks)


# ---- data ----------------------------------------------------------------------------------------------

def demonstrations(executor, task_index: int, num_tasks: int, setting_seeds, steps: int, chunk_len: int,
                   noise: float, seed: int):
    """DART demonstrations of one task: (x float32[S, 39 + T], plans float32[S, K, 4], success_once float)."""
    rec = executor.reset_many(np.asarray(setting_seeds), "training")
    onehot = np.eye(num_tasks, dtype=np.float32)[task_index]
    xs, plans, succ = [], [], np.zeros(len(setting_seeds), bool)
    for t in range(steps):
        out = executor.call("expert_plan", rec, chunk_len, noise, seed * 100003 + t, True)
        xs.append(np.concatenate([rec["obs"], np.tile(onehot, (len(rec["obs"]), 1))], axis=1))
        plans.append(out["plan"])
        succ |= out["success"]
        rec = {k: out[k] for k in ("sim", "script", "obs")}
    return np.concatenate(xs), np.concatenate(plans), float(succ.mean())


def learner_rollouts(executor, policy, task_index: int, num_tasks: int, seeds, steps: int, chunk_len: int,
                     temperature: float, key):
    """DAgger data of one task: the learner drives; (x, expert plan labels, success_once) per chunk boundary."""
    rec = executor.reset_many(np.asarray(seeds), "training")
    n = len(seeds)
    onehot = np.tile(np.eye(num_tasks, dtype=np.float32)[task_index], (n, 1))
    sample = jax.jit(jax.vmap(lambda k, o: policy.decode(sample_chunk(k, policy, o, temperature))))
    xs, plans, succ = [], [], np.zeros(n, bool)
    for c in range(steps // chunk_len):
        x = np.concatenate([rec["obs"], onehot], axis=1)
        labels = executor.call("expert_plan", rec, chunk_len)
        acts = np.asarray(sample(jax.random.split(jax.random.fold_in(key, c), n), jnp.asarray(x)), np.float32)
        out = executor.step({"sim": rec["sim"], "script": rec["script"]}, acts)
        xs.append(x)
        plans.append(labels["plan"])
        succ |= out["success"].any(1)
        rec = {k: out[k] for k in ("sim", "script", "obs")}
    return np.concatenate(xs), np.concatenate(plans), float(succ.mean())


# ---- fit -------------------------------------------------------------------------------------------------

def train(config: MetaWorldTrainConfig, x: np.ndarray, plans: np.ndarray):
    """BC fit (``policies.bc.fit_standardised_head`` on ``features``) -> (MetaWorldChunkPolicy, info)."""
    low, high = action_bounds(plans, "minmax")
    f = np.asarray(features(jnp.asarray(x), len(config.tasks)))
    policy, info = fit_standardised_head(config, f, plans, low, high, FINE_INDEX, provenance=x)
    return MetaWorldChunkPolicy(policy, len(config.tasks)), info


def cache_stem(cache_dir, config: MetaWorldTrainConfig) -> Path:
    return Path(cache_dir) / f"metaworld_mt_{config.digest()}"


def save(stem, policy: MetaWorldChunkPolicy, meta: dict):
    return save_policy(stem, policy.inner, dict(meta, num_tasks=policy.num_tasks))


def load(stem) -> tuple[MetaWorldChunkPolicy, dict]:
    inner, meta = load_policy(stem)
    return MetaWorldChunkPolicy(inner, int(meta["num_tasks"])), meta


def load_or_train(cache_dir=DEFAULT_CACHE_DIR, config: MetaWorldTrainConfig = MetaWorldTrainConfig(),
                  verbose: bool = False):
    """The cached policy for ``config`` if present, else collect, train, cache. Returns (policy, meta).

    Collection runs in a pool of ``config.workers`` processes per task with one fixed slice per
    worker; results do not depend on the schedule anyway (restores are exact)."""
    from worldmodels import executors
    from worldmodels.metaworld.sim import MetaWorldSims
    from worldmodels.metaworld.world import EPISODE_STEPS, DEFAULT_EPISODE_STEPS

    config.validate()
    stem = cache_stem(cache_dir, config)
    hit = cached(stem, load, {"config": config.to_json()})
    if hit is not None:
        return hit
    ensure_cache_dir(cache_dir)
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if verbose else (lambda s: None)
    T, K = len(config.tasks), config.chunk_len
    pools = {t: executors.WorkerPool(MetaWorldSims(t), num_workers=config.workers, slices_per_worker=1)
             for t in config.tasks}
    t0 = time.perf_counter()
    try:
        xs, ps, stats = [], [], {"expert_success_once": {}, "dagger_success_once": {}}
        for i, task in enumerate(config.tasks):
            steps = EPISODE_STEPS.get(task, DEFAULT_EPISODE_STEPS)
            seeds = 10_000_000 + config.seed * 100_000 + i * 10_000 + np.arange(config.demo_episodes)
            x, p, s = demonstrations(pools[task], i, T, seeds, steps, K, config.expert_noise, config.seed + i)
            xs.append(x), ps.append(p)
            stats["expert_success_once"][task] = s
            log(f"metaworld policy: {task}: {x.shape[0]} demonstration examples, noisy expert success {s:.2f} "
                f"({time.perf_counter() - t0:.0f}s)")
        x, p = np.concatenate(xs), np.concatenate(ps)
        t1 = time.perf_counter()
        policy, info = train(config, x, p)
        log(f"metaworld policy: BC fit on {x.shape[0]} examples in {time.perf_counter() - t1:.0f}s "
            f"(loss {info['initial_loss']:.1f} -> {info['final_loss']:.1f})")
        rounds = []
        for r in range(config.dagger_rounds):
            tr = time.perf_counter()
            succ = {}
            for i, task in enumerate(config.tasks):
                steps = EPISODE_STEPS.get(task, DEFAULT_EPISODE_STEPS)
                seeds = 20_000_000 + r * 1_000_000 + config.seed * 100_000 + i * 10_000 + np.arange(config.dagger_episodes)
                key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 100 + 10 * r + i)
                xd, pd, s = learner_rollouts(pools[task], policy, i, T, seeds, steps, K, config.dagger_temperature, key)
                x, p = np.concatenate([x, xd]), np.concatenate([p, pd])
                succ[task] = s
            t4 = time.perf_counter()
            policy, info = train(config, x, p)
            rounds.append({"learner_success_once_before_refit": succ, "examples": int(x.shape[0]),
                           "rollout_seconds": round(t4 - tr, 1), "train_seconds": round(time.perf_counter() - t4, 1),
                           "final_loss": info["final_loss"]})
            log(f"metaworld policy: DAgger round {r + 1}: learner success (T={config.dagger_temperature}) {succ}; "
                f"refit on {x.shape[0]} examples ({time.perf_counter() - t0:.0f}s)")
    finally:
        for pool in pools.values():
            pool.close()
    total = time.perf_counter() - t0
    meta = {"config": config.to_json(), "expert": stats, "train": info, "dagger": rounds,
            "total_seconds": round(total, 1)}
    save(stem, policy, meta)
    log(f"metaworld policy: trained in {total:.0f}s; cached at {stem}.npz/.json")
    return policy, meta


if __name__ == "__main__":
    sys.exit(load_or_train_command("python -m policies.metaworld_policy", "Meta-World multi-task policy", load_or_train,
                                   MetaWorldTrainConfig, DEFAULT_CACHE_DIR))
