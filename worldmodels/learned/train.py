"""Training, held-out evaluation and the on-disk cache of the learned toy world model.

    from worldmodels.learned.train import load_or_train_learned_model
    params, meta = load_or_train_learned_model(policy, policy_id="<weights fingerprint>")

Data: ``worldmodels.learned.data.collect_transitions`` in the **training setting only** (the base
policy plus exploration noise). The last ``heldout_fraction`` of the episodes is held out. Loss
(per transition, summed; paper.md has no learned model, this is the usual maximum likelihood of a
stochastic dynamics model): the categorical cross-entropy of who is held after the chunk, the
Gaussian negative log-likelihood of the gripper's displacement, the binary cross-entropy of the
closed flag; per present object the binary cross-entropy of "stays put" (slots not held after the
chunk) and the Gaussian negative log-likelihood of its position relative to ``object_base`` (when it
did not stay put); and the binary cross-entropies of the K per-step success flags. Gaussians are in
units of the data's std; stages 2 and 3 are teacher-forced with the true holder, gripper move and
object positions. Optimiser:
optax AdamW with a cosine-decayed learning rate, minibatches drawn with replacement, the whole
training one jitted ``lax.scan``; deterministic for ``LearnedTrainConfig.seed``.

Ensemble (``members = K > 1``): K fits in one ``vmap``, member k with its own initial weights,
minibatch stream and bootstrap resample of the training transitions (the displacement scales are
the data's, shared). Aggregation (``aggregation_rounds = R``): after the fit, R rounds of
``data.collect_planned_transitions`` (Power-SMC in the current model, acting in the real training
setting) whose transitions join the training data, each followed by a refit from scratch.

Cache: ``<cache_dir>/toy_learned_<digest>.npz`` (weights, scales) + ``.json`` (config, policy id,
data hash, held-out metrics, seconds), keyed by the digest of the config and the policy id (the
data depend on the policy's weights), written atomically, no pickle (``allow_pickle=False``).
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

import psmc
from worldmodels.learned.model import (STILL, LearnedParams, LearnedWorld, gaussian_log_density, init_params, object_base, predict,
                                 stage_one, stage_two, success_logits)
from policies.cache import (bytes_digest, cached, ensure_cache_dir, json_digest, load_checkpoint, prefixed,
                            save_checkpoint)
from policies.validate import check_fields
from worldmodels.learned.ensemble import EnsembleWorld, member
from worldmodels.learned.data import (Exploration, Transitions, collect_planned_transitions, collect_transitions,
                                      concatenate, subset)
from worldmodels.toy import make_world

TRAINING_VERSION = "toy-learned-2"  # bump when the model, the data or the training change behaviour
DEFAULT_CACHE_DIR = ".cache/worldmodels"


@dataclasses.dataclass(frozen=True)
class LearnedTrainConfig:
    """Everything that determines a trained model besides the policy (part of the cache key)."""

    seed: int = 0
    num_episodes: int = 2048
    heldout_fraction: float = 0.1
    steps: int = 3000
    batch_size: int = 256
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    hidden: int = 128
    layers: int = 2
    temperatures: tuple = Exploration().temperatures
    noisy_chunk_prob: float = Exploration().noisy_chunk_prob
    action_noise: float = Exploration().action_noise
    grip_flip: float = Exploration().grip_flip
    setting: str = "training"
    version: str = TRAINING_VERSION
    members: int = 1  # ensemble size K (worldmodels.learned.ensemble): K > 1 fits K models on bootstrap resamples
    aggregation_rounds: int = 0  # rounds of data aggregation (see train); 0: exploration data only
    aggregation_episodes: int = 256  # planner episodes per round
    aggregation_particles: int = 64  # the aggregating planner: psmc with N particles,
    aggregation_horizon: int = 3  # horizon P (the rest Table A1's, ramp scaled as bench's --horizon)

    def validate(self) -> "LearnedTrainConfig":
        check_fields(self, positive_ints=("num_episodes", "steps", "batch_size", "hidden", "layers", "members",
                                          "aggregation_episodes", "aggregation_particles", "aggregation_horizon"),
                     nonnegative_ints=("aggregation_rounds",), seeds=("seed",), positive_numbers=("learning_rate",),
                     nonnegative_numbers=("weight_decay",))
        if self.num_episodes < 2:
            raise ValueError(f"num_episodes: expected >= 2 (some are held out), got {self.num_episodes!r}")
        if not 0.0 < self.heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction: expected in (0, 1), got {self.heldout_fraction!r}")
        if self.setting != "training":
            raise ValueError(f"setting: the learned model is trained on the training setting only, got {self.setting!r}")
        self.exploration()  # validates the exploration fields
        return self

    def aggregation_planner(self):
        """The psmc.PowerSMCConfig of the aggregation rounds: Table A1's (the config's defaults) with
        N = aggregation_particles, over P = aggregation_horizon chunks (``with_horizon``: the ramp's 7 of
        10 chunks scaled to ceil(0.7 P))."""
        return psmc.PowerSMCConfig(num_particles=self.aggregation_particles).with_horizon(self.aggregation_horizon)

    def exploration(self) -> Exploration:
        e = Exploration(tuple(self.temperatures), self.noisy_chunk_prob, self.action_noise, self.grip_flip)
        if len(e.temperatures) < 1 or min(e.temperatures) <= 0:
            raise ValueError(f"temperatures: expected positive temperatures, got {self.temperatures!r}")
        for field in ("noisy_chunk_prob", "grip_flip"):
            if not 0.0 <= getattr(e, field) <= 1.0:
                raise ValueError(f"{field}: expected in [0, 1], got {getattr(e, field)!r}")
        if not e.action_noise >= 0:
            raise ValueError(f"action_noise: expected >= 0, got {e.action_noise!r}")
        return e

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["temperatures"] = [float(t) for t in self.temperatures]
        # fields at their "off" values are left out: the cache keys (and models) of before they existed stay valid
        if d["members"] == 1:
            del d["members"]
        if d["aggregation_rounds"] == 0:
            for k in ("aggregation_rounds", "aggregation_episodes", "aggregation_particles", "aggregation_horizon"):
                del d[k]
        return d

    def digest(self, policy_id: str) -> str:
        """Short stable hash of the config and the policy id (the cache key)."""
        return json_digest({"config": self.to_json(), "policy": policy_id})


PRESETS = {
    "default": LearnedTrainConfig(),
    # a plumbing check (tests, smoke runs): trains in seconds, predicts poorly
    "tiny": LearnedTrainConfig(num_episodes=64, steps=50, batch_size=64, hidden=16, layers=1),
}


def preset(name: str) -> LearnedTrainConfig:
    if name not in PRESETS:
        raise ValueError(f"preset: unknown learned-model preset {name!r}; expected one of {list(PRESETS)}")
    return PRESETS[name]


# -- loss and fit ----------------------------------------------------------------------------------

def transition_loss(params: LearnedParams, appearance, state, actions, next_state, success) -> jnp.ndarray:
    """The negative log-likelihood of one transition (see the module docstring), float[]."""
    one = stage_one(params, appearance, state, actions)
    holder = next_state.held
    nll_holder = -jax.nn.log_softmax(one.holder_logits)[holder + 1]
    move = (next_state.gripper - state.gripper) / params.gripper_scale
    z_g = (move - one.gripper_mean) / jnp.exp(one.gripper_log_std)
    nll_grip = -gaussian_log_density(z_g, one.gripper_log_std)
    nll_closed = optax.sigmoid_binary_cross_entropy(one.closed_logit, next_state.closed.astype(jnp.float32))
    two = stage_two(params, appearance, state, actions, holder, move)
    held_after, stayed = stay_targets(state, next_state)
    nll_stay = jnp.where(held_after, 0.0, optax.sigmoid_binary_cross_entropy(two.stay_logit, stayed.astype(jnp.float32)))
    target = (next_state.obj_pos - object_base(state, holder, next_state.gripper)) / params.obj_scale
    z_o = (target - two.obj_mean) / jnp.exp(two.obj_log_std)
    nll_obj = nll_stay + jnp.where(stayed, 0.0, -gaussian_log_density(z_o, two.obj_log_std))
    nll_obj = jnp.sum(jnp.where(state.obj_present, nll_obj, 0.0))
    logits = success_logits(params, state, actions, holder, next_state.obj_pos)
    nll_success = jnp.sum(optax.sigmoid_binary_cross_entropy(logits, success.astype(jnp.float32)))
    return nll_holder + nll_grip + nll_closed + nll_obj + nll_success


def stay_targets(state, next_state):
    """(held_after, stayed) bool[..., MAX_OBJECTS]: the slot is held after the chunk; it is not and
    moved less than STILL (the point mass of the object model)."""
    held_after = next_state.held[..., None] == jnp.arange(state.obj_pos.shape[-2])
    moved = jnp.sum(jnp.abs(next_state.obj_pos - state.obj_pos), axis=-1)
    return held_after, ~held_after & (moved < STILL)


def batch_loss(weights, scales, appearance, batch: Transitions) -> jnp.ndarray:
    params = LearnedParams(weights, *scales)
    per = jax.vmap(transition_loss, in_axes=(None, None, 0, 0, 0, 0))(
        params, appearance, batch.state, batch.actions, batch.next_state, batch.success)
    return jnp.mean(per)


def _fit_one(weights, scales, appearance, data: Transitions, key, steps, batch, learning_rate, weight_decay,
             pool=None):
    """AdamW (cosine-decayed learning rate, clipped gradients) as one scan; (weights, losses[steps]).
    Minibatches are drawn with replacement from the transitions, or from ``pool`` int32[n] (indices
    into them: a bootstrap resample) when given."""
    opt = optax.chain(optax.clip_by_global_norm(10.0),
                      optax.adamw(optax.cosine_decay_schedule(learning_rate, steps), weight_decay=weight_decay))
    num = data.actions.shape[0] if pool is None else pool.shape[0]

    def body(carry, k):
        w, s = carry
        idx = jax.random.randint(k, (batch,), 0, num)
        idx = idx if pool is None else pool[idx]
        mb = jax.tree_util.tree_map(lambda x: x[idx], data)
        loss, grads = jax.value_and_grad(batch_loss)(w, scales, appearance, mb)
        upd, s = opt.update(grads, s, w)
        return (optax.apply_updates(w, upd), s), loss

    (weights, _), losses = jax.lax.scan(body, (weights, opt.init(weights)), jax.random.split(key, steps))
    return weights, losses


FIT_STATIC = ("steps", "batch", "learning_rate", "weight_decay")
_fit = jax.jit(_fit_one, static_argnames=FIT_STATIC)


@partial(jax.jit, static_argnames=FIT_STATIC)
def _fit_members(weights, scales, appearance, data: Transitions, keys, pools, steps, batch, learning_rate,
                 weight_decay):
    """K fits at once (weights leaves [K, ...], keys [K], pools int32[K, n]); (weights, losses[K, steps])."""
    fit = partial(_fit_one, steps=steps, batch=batch, learning_rate=learning_rate, weight_decay=weight_decay)
    return jax.vmap(lambda w, k, p: fit(w, scales, appearance, data, k, pool=p))(weights, keys, pools)


def displacement_scales(data: Transitions) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(gripper_scale, obj_scale) float[2]: per-axis std of the gripper's displacements and of the
    objects' Gaussian targets (position after the chunk minus ``object_base``, present slots that
    did not stay put), floored at 1e-3."""
    dg = np.asarray(data.next_state.gripper - data.state.gripper)
    base = jax.vmap(object_base)(data.state, data.next_state.held, data.next_state.gripper)
    do = np.asarray(data.next_state.obj_pos - base).reshape(-1, 2)
    _, stayed = stay_targets(data.state, data.next_state)
    use = np.asarray(data.state.obj_present & ~stayed).reshape(-1)
    obj = do[use].std(0) if use.sum() > 1 else np.ones(2)
    return (jnp.asarray(np.maximum(dg.std(0), 1e-3), jnp.float32), jnp.asarray(np.maximum(obj, 1e-3), jnp.float32))


@jax.jit
def _mode_batch(params, appearance, data: Transitions):
    return jax.vmap(lambda s, a: predict(params, appearance, s, a, None))(data.state, data.actions)


def heldout_metrics(params: LearnedParams, world, data: Transitions) -> dict:
    """Mode-prediction quality on ``data`` (one chunk from the true state, actions as executed):
    gripper_error / target_error: mean Euclidean error (table units) of the gripper and the target
    object; holder_accuracy; closed_accuracy; success_accuracy (per step); nll (mean loss)."""
    pred, info = _mode_batch(params, world.obj_appearance, data)
    t = np.asarray(data.state.target_obj)
    rows = np.arange(t.shape[0])
    tgt_pred = np.asarray(pred.obj_pos)[rows, t]
    tgt_true = np.asarray(data.next_state.obj_pos)[rows, t]
    nll = float(jax.jit(batch_loss)(params.weights, (params.gripper_scale, params.obj_scale), world.obj_appearance, data))
    return {
        "transitions": int(t.shape[0]),
        "gripper_error": float(np.linalg.norm(np.asarray(pred.gripper - data.next_state.gripper), axis=-1).mean()),
        "target_error": float(np.linalg.norm(tgt_pred - tgt_true, axis=-1).mean()),
        "holder_accuracy": float((np.asarray(pred.held) == np.asarray(data.next_state.held)).mean()),
        "closed_accuracy": float((np.asarray(pred.closed) == np.asarray(data.next_state.closed)).mean()),
        "success_accuracy": float((np.asarray(info["success"]) == np.asarray(data.success)).mean()),
        "nll": nll,
    }


def transitions_hash(data: Transitions) -> str:
    """sha256 of the transitions' bytes (provenance recorded next to the weights; keys as their data)."""
    return bytes_digest(np.asarray(jax.random.key_data(leaf) if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key)
                                   else leaf) for leaf in jax.tree_util.tree_leaves(data))


def split(data: Transitions, num_episodes: int, heldout_fraction: float) -> tuple[Transitions, Transitions]:
    """(train, held out): the last ceil(fraction * E) episodes are held out."""
    held = max(1, int(np.ceil(heldout_fraction * num_episodes)))
    mask = np.asarray(data.episode) >= num_episodes - held
    return subset(data, ~mask), subset(data, mask)


def fit_model(config: LearnedTrainConfig, key, world, train_data: Transitions, scales):
    """(LearnedParams, losses[steps]): one model, or ``config.members`` stacked members (member k: its
    own initial weights, minibatch stream and bootstrap resample of ``train_data``; losses: their
    mean), fitted from scratch. Deterministic for ``key``."""
    fit_args = (config.steps, min(config.batch_size, train_data.actions.shape[0]), config.learning_rate,
                config.weight_decay)
    if config.members == 1:
        weights = init_params(jax.random.fold_in(key, 2), config.hidden, config.layers).weights
        weights, losses = _fit(weights, scales, world.obj_appearance, train_data, jax.random.fold_in(key, 3), *fit_args)
        return LearnedParams(weights, *scales), np.asarray(losses)
    k_init, k_fit, k_boot = (jax.random.split(jax.random.fold_in(key, i), config.members) for i in (2, 3, 4))
    inits = [init_params(k, config.hidden, config.layers).weights for k in k_init]
    weights = jax.tree_util.tree_map(lambda *w: jnp.stack(w), *inits)
    n = train_data.actions.shape[0]
    pools = jax.vmap(lambda k: jax.random.randint(k, (n,), 0, n))(k_boot)
    weights, losses = _fit_members(weights, scales, world.obj_appearance, train_data, k_fit, pools, *fit_args)
    return LearnedParams(weights, *scales), np.asarray(losses).mean(0)


def planner_world(params: LearnedParams, world, members: int):
    """The world model of ``params``: LearnedWorld (one model) or EnsembleWorld (``members`` stacked)."""
    return LearnedWorld(params, world) if members == 1 else EnsembleWorld(params, world)


def model_heldout_metrics(params: LearnedParams, world, heldout: Transitions, members: int) -> dict:
    """heldout_metrics of one model, or the members' mean for an ensemble."""
    if members == 1:
        return heldout_metrics(params, world, heldout)
    per_member = [heldout_metrics(member(params, k), world, heldout) for k in range(members)]
    out = {name: float(np.mean([m[name] for m in per_member])) for name in per_member[0]}
    out["transitions"] = per_member[0]["transitions"]
    return out


def train(policy, config: LearnedTrainConfig = LearnedTrainConfig(), verbose: bool = False):
    """Collect data with ``policy`` and train; then ``config.aggregation_rounds`` rounds of data
    aggregation: the planner (``config.aggregation_planner()``) plans in the current model and acts
    in the real training setting for ``aggregation_episodes`` episodes, its transitions join the
    training data, and the model is refitted from scratch (same initial weights and displacement
    scales). Returns (LearnedParams, info: data hash, sizes, losses, held-out metrics (on the
    exploration data's held-out episodes), per-round planner success and data, seconds)."""
    config.validate()
    world = make_world(config.setting)
    key = jax.random.PRNGKey(config.seed)
    t0 = time.perf_counter()
    data = collect_transitions(world, policy, jax.random.fold_in(key, 1), config.num_episodes, config.exploration())
    jax.block_until_ready(data)
    t_data = time.perf_counter() - t0
    train_data, heldout = split(data, config.num_episodes, config.heldout_fraction)
    scales = displacement_scales(train_data)
    if verbose:
        print(f"learned model: {train_data.actions.shape[0]} training / {heldout.actions.shape[0]} held-out "
              f"transitions collected in {t_data:.1f} s; training {config.steps} steps"
              f"{f' x {config.members} members' if config.members > 1 else ''} ...", file=sys.stderr, flush=True)
    params, losses = fit_model(config, key, world, train_data, scales)
    rounds = []
    for r in range(1, config.aggregation_rounds + 1):
        t_round = time.perf_counter()
        new = collect_planned_transitions(world, planner_world(params, world, config.members), policy, jax.random.fold_in(key, 100 + r),
                                          config.aggregation_episodes, config.aggregation_planner())
        success = np.asarray(new.success).reshape(config.aggregation_episodes, -1).any(-1)
        train_data = concatenate(train_data, new)
        params, losses = fit_model(config, key, world, train_data, scales)
        rounds.append({"round": r, "planner_success_once": float(success.mean()),
                       "added_transitions": int(new.actions.shape[0]),
                       "train_transitions": int(train_data.actions.shape[0]),
                       "seconds": round(time.perf_counter() - t_round, 1)})
        if verbose:
            print(f"learned model: aggregation round {r}: the planner succeeded in {success.mean():.3f} of "
                  f"{config.aggregation_episodes} training episodes; refitted on {train_data.actions.shape[0]} "
                  "transitions", file=sys.stderr, flush=True)
    info = {
        "data_hash": transitions_hash(data),
        "train_transitions": int(train_data.actions.shape[0]),
        "heldout_transitions": int(heldout.actions.shape[0]),
        "initial_loss": float(losses[: min(10, len(losses))].mean()),
        "final_loss": float(losses[-min(100, len(losses)):].mean()),
        "heldout": model_heldout_metrics(params, world, heldout, config.members),  # an ensemble's: the members' mean
        **({"aggregation": rounds} if rounds else {}),
        "collect_seconds": round(t_data, 1),
        "train_seconds": round(time.perf_counter() - t0 - t_data, 1),
    }
    return params, info


# -- cache -----------------------------------------------------------------------------------------

def cache_stem(cache_dir: str | os.PathLike, config: LearnedTrainConfig, policy_id: str) -> Path:
    return Path(cache_dir) / f"toy_learned_{config.digest(policy_id)}"


def save_model(stem: str | os.PathLike, params: LearnedParams, meta: dict) -> tuple[Path, Path]:
    """Write ``stem.npz`` (weights, scales) and ``stem.json`` (meta): ``policies.cache.save_checkpoint``."""
    arrays = {**{f"weights/{k}": v for k, v in params.weights.items()},
              "gripper_scale": params.gripper_scale, "obj_scale": params.obj_scale}
    return save_checkpoint(stem, arrays, meta)


def load_model(stem: str | os.PathLike) -> tuple[LearnedParams, dict]:
    """Read ``stem.npz`` + ``stem.json``; FileNotFoundError naming ``stem`` if either is missing."""
    arrays, meta = load_checkpoint(stem, "learned model")
    params = LearnedParams(prefixed(arrays, "weights"), jnp.asarray(arrays["gripper_scale"]),
                           jnp.asarray(arrays["obj_scale"]))
    return params, meta


def load_or_train_learned_model(policy, policy_id: str, cache_dir: str | os.PathLike = DEFAULT_CACHE_DIR,
                                config: LearnedTrainConfig | str = "default", verbose: bool = False):
    """The learned toy model for ``policy`` (identified by ``policy_id``, e.g. the fingerprint of its
    weights: it is part of the cache key) and ``config`` (a LearnedTrainConfig or a preset name),
    from the cache when a complete entry with the same config exists, else trained and cached.
    Returns (LearnedParams, meta)."""
    if not isinstance(policy_id, str) or not policy_id:
        raise ValueError(f"policy_id: expected a non-empty string identifying the policy, got {policy_id!r}")
    config = preset(config) if isinstance(config, str) else config
    config.validate()
    stem = cache_stem(cache_dir, config, policy_id)
    hit = cached(stem, load_model, {"config": config.to_json(), "policy_id": policy_id})
    if hit is not None:
        return hit
    ensure_cache_dir(cache_dir)
    if verbose:
        print(f"training learned toy world model {stem.name} ...", file=sys.stderr, flush=True)
    params, info = train(policy, config, verbose=verbose)
    meta = {"config": config.to_json(), "policy_id": policy_id, "digest": config.digest(policy_id), **info}
    save_model(stem, params, meta)
    if verbose:
        h = info["heldout"]
        print(f"learned model trained in {info['collect_seconds'] + info['train_seconds']:.0f} s; held out: gripper "
              f"{h['gripper_error']:.4f}, target object {h['target_error']:.4f}, holder accuracy "
              f"{h['holder_accuracy']:.3f}", file=sys.stderr, flush=True)
    return params, meta


def planner_models(policy, policy_id: str, world_for_setting, cache_dir: str | os.PathLike = DEFAULT_CACHE_DIR,
                   config: LearnedTrainConfig | str = "default", members: int | None = None,
                   aggregation_rounds: int | None = None, verbose: bool = False):
    """For ``bench``: (model_world_for_setting, info, params). ``model_world_for_setting(name)`` is the
    :class:`LearnedWorld` of the setting whose real world ``world_for_setting(name)`` gives (the
    model's weights are the same for every setting; the world provides observe and appearance);
    ``info`` identifies the model (preset, digest, training version, ensemble size) for config.json.
    ``members``: the ensemble size K (None: the config's); K > 1 gives :class:`EnsembleWorld`.
    ``aggregation_rounds``: rounds of data aggregation (None: the config's)."""
    name = config if isinstance(config, str) else "custom"
    config = preset(config) if isinstance(config, str) else config
    if members is not None:
        config = dataclasses.replace(config, members=members)
    if aggregation_rounds is not None:
        config = dataclasses.replace(config, aggregation_rounds=aggregation_rounds)
    params, meta = load_or_train_learned_model(policy, policy_id, cache_dir, config, verbose)

    members = config.members  # the cache entry was found for this config (its JSON omits the defaults)

    def model_world_for_setting(setting: str):
        return planner_world(params, world_for_setting(setting), members)

    rounds = config.aggregation_rounds
    info = {"name": "learned", "preset": name, "digest": meta["digest"], "version": meta["config"]["version"],
            **({"members": members} if members > 1 else {}), **({"aggregation_rounds": rounds} if rounds else {})}
    return model_world_for_setting, info, params
