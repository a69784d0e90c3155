"""Behaviour cloning of the binned chunk head on toy-expert demonstrations (optax, cross-entropy).

Loss (per example): sum over the J slots of the cross-entropy between the head's softmax over bins
and the bin of the expert's action (paper.md A.3 head; OpenVLA-OFT style tokenisation), averaged
over a minibatch. Deterministic for ``TrainConfig.seed``: demonstrations, initialisation and
minibatch order are all drawn from it, and training runs as one jitted ``lax.scan``.

``fit_standardised_head`` is the same fit for the simulator policies (ManiSkill, Meta-World): inputs
standardised, fine features tanh(x / FINE_SCALE), the standardisation folded into the first layer after
(``fold_standardisation``), labels tokenised within ``action_bounds``.
"""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from policies import mlp
from policies.binned import actions_to_tokens, make_policy
from policies.cache import bytes_digest, json_digest
from policies.validate import check_fields
from policies.toy_expert import ToyExpertConfig, chunk_dataset, generate_demonstrations
from worldmodels.toy import OBS_LAYOUT, make_world

# Bump when the world, the expert or the training code changes behaviour: it is part of the cache key.
TRAINING_VERSION = "toy-bc-4"


@dataclasses.dataclass(frozen=True)
class HeadFitConfig:
    """How every trained chunk policy fits its binned MLP head (policies.mlp) with AdamW: steps, batch size,
    learning rate, weight decay, hidden width, slot embedding, bins (the defaults are the ManiSkill and
    Meta-World policies'). The policies' training configs extend it; their cache keys hash the JSON of all
    fields with sorted keys, so where a field is declared does not change a key."""

    steps: int = 3000
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    hidden: int = 512
    slot_embed: int = 32
    num_bins: int = 256

    def check_head_fit(self) -> None:
        """ValueError naming the first fit field out of range."""
        check_fields(self, positive_ints=("steps", "batch_size", "hidden", "slot_embed", "num_bins"),
                     positive_numbers=("learning_rate",), nonnegative_numbers=("weight_decay",))


@dataclasses.dataclass(frozen=True)
class TrainConfig(HeadFitConfig):
    """Everything that determines a trained toy policy (JSON-serialisable; part of the cache key)."""

    seed: int = 0
    num_episodes: int = 1024
    batch_size: int = 128
    learning_rate: float = 3e-3
    hidden: int = 256
    fine_features: bool = True
    setting: str = "training"
    expert_noise: float = ToyExpertConfig().noise
    expert_disturbance: float = ToyExpertConfig().disturbance
    grip_flip: float = ToyExpertConfig().grip_flip
    version: str = TRAINING_VERSION

    def validate(self) -> "TrainConfig":
        self.check_head_fit()
        check_fields(self, positive_ints=("num_episodes",), seeds=("seed",),
                     nonnegative_numbers=("expert_noise", "expert_disturbance", "grip_flip"))
        if self.setting != "training":
            raise ValueError(f"setting: the toy policy is trained on the training setting only, got {self.setting!r}")
        return self

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """Short stable hash of the config (the cache key)."""
        return json_digest(self.to_json())


def make_dataset(config: TrainConfig):
    """(obs float[S, D], tokens int32[S, J], action_low float[3], action_high float[3]) from the expert;
    the bounds are the per-dimension min/max of the demonstrated actions."""
    world = make_world(config.setting)
    key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 1)
    demos = generate_demonstrations(world, key, config.num_episodes, ToyExpertConfig(noise=config.expert_noise, disturbance=config.expert_disturbance, grip_flip=config.grip_flip))
    obs, chunks = chunk_dataset(demos)
    flat = np.asarray(chunks).reshape(-1, chunks.shape[-1])
    # OpenVLA-OFT normalises with per-dimension statistics of the training actions; it offers q01/q99
    # ("BOUNDS_Q99") and min/max ("BOUNDS"). q01/q99 clips the rare large corrective moves of this
    # expert (dx spans about [-0.24, 0.53] between its 1% and 99% quantiles), so min/max is used.
    low = flat.min(axis=0).astype(np.float32)
    high = flat.max(axis=0).astype(np.float32)
    tokens = actions_to_tokens(chunks, jnp.asarray(low), jnp.asarray(high), config.num_bins)
    return obs, tokens, jnp.asarray(low), jnp.asarray(high)


def data_hash(obs, tokens) -> str:
    """sha256 of the training arrays' bytes (provenance recorded next to the cached weights)."""
    return bytes_digest([np.asarray(obs, np.float32), np.asarray(tokens, np.int32)])


def cross_entropy(params, obs, tokens, fine_index=None):
    """Mean over the batch of the per-slot cross-entropies summed over slots.
    obs float[b, D], tokens int32[b, J]."""
    logits = jax.vmap(mlp.apply, in_axes=(None, 0, None))(params, obs, fine_index)  # [b, J, B]
    logp = jax.nn.log_softmax(logits, axis=-1)
    nll = -jnp.take_along_axis(logp, tokens[..., None], axis=-1)[..., 0]
    return jnp.mean(jnp.sum(nll, axis=-1))


@partial(jax.jit, static_argnames=("steps", "batch", "learning_rate", "weight_decay"))
def _fit(params, obs, tokens, fine_index, key, steps, batch, learning_rate, weight_decay):
    """AdamW (cosine-decayed learning rate) on minibatches drawn with replacement, as one scan.
    Returns (params, losses float[steps])."""
    opt = optax.adamw(optax.cosine_decay_schedule(learning_rate, steps), weight_decay=weight_decay)
    num = obs.shape[0]

    def body(carry, k):
        p, s = carry
        idx = jax.random.randint(k, (batch,), 0, num)
        loss, grads = jax.value_and_grad(cross_entropy)(p, obs[idx], tokens[idx], fine_index)
        upd, s = opt.update(grads, s, p)
        return (optax.apply_updates(p, upd), s), loss

    (params, _), losses = jax.lax.scan(body, (params, opt.init(params)), jax.random.split(key, steps))
    return params, losses


def train(config: TrainConfig = TrainConfig()):
    """Train the toy chunk policy. Returns (BinnedChunkPolicy, info dict: data hash, number of
    examples, initial and final loss)."""
    config.validate()
    obs, tokens, low, high = make_dataset(config)
    num = obs.shape[0]
    # fine-scale copies of the relative-position features (gripper -> objects / receptacles)
    fine = tuple(i for n, sl in OBS_LAYOUT.items() if n.endswith("_rel") for i in range(sl.start, sl.stop))
    head = mlp.MLPConfig(obs_dim=obs.shape[1], fine_index=fine if config.fine_features else (),
                         hidden=config.hidden, slot_embed=config.slot_embed, chunk_len=tokens.shape[1] // low.shape[0],
                         action_dim=low.shape[0], num_bins=config.num_bins)
    fine_index = jnp.asarray(head.fine_index, jnp.int32)
    key = jax.random.PRNGKey(config.seed)
    params = mlp.init(jax.random.fold_in(key, 2), head)
    params, losses = _fit(params, obs, tokens, fine_index, jax.random.fold_in(key, 3), config.steps,
                          min(config.batch_size, num), config.learning_rate, config.weight_decay)
    losses = np.asarray(losses)
    policy = make_policy(params, low, high, head.fine_index)
    info = {
        "data_hash": data_hash(obs, tokens),
        "num_examples": int(num),
        "final_loss": float(losses[-100:].mean()),
        "initial_loss": float(losses[:10].mean()),
    }
    return policy, info


def fold_standardisation(params: dict, mean: np.ndarray, std: np.ndarray) -> dict:
    """Parameters that take raw observations: the first ``D = len(mean)`` input rows of ``w1`` are
    rescaled, ``mlp.apply(folded, x, fine) == mlp.apply(params, concat((x - mean) / std, f(x)))``
    for any extra (fine-feature) rows ``f(x)`` after them."""
    d = mean.shape[0]
    w1 = params["w1"]
    b1 = params["b1"] - (mean / std) @ w1[:d]
    return dict(params, w1=jnp.concatenate([w1[:d] / std[:, None], w1[d:]], axis=0), b1=b1)


def action_bounds(chunks: np.ndarray, bounds: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension normalisation bounds (OpenVLA-OFT): "minmax" keeps every demonstrated action,
    "q01q99" clips the rarest 1% at each end (and with it the expert's large corrections)."""
    flat = chunks.reshape(-1, chunks.shape[-1])
    if bounds == "minmax":
        low, high = flat.min(axis=0), flat.max(axis=0)
    else:
        low, high = np.quantile(flat, 0.01, axis=0), np.quantile(flat, 0.99, axis=0)
    high = np.where(high - low < 1e-6, low + 1.0, high)  # a constant dimension still gets a range
    return low.astype(np.float32), high.astype(np.float32)


def fit_standardised_head(config: HeadFitConfig, obs: np.ndarray, chunks: np.ndarray, low: np.ndarray,
                          high: np.ndarray, fine=(), provenance: np.ndarray | None = None):
    """BC of the binned MLP head on standardised inputs -> (BinnedChunkPolicy on raw inputs, info).

    obs float[S, D] (the policy's inputs), chunks float[S, K, A] (the action labels, tokenised in
    [low, high] with ``config.num_bins`` bins); the network sees (obs - mean) / std and tanh(obs[:, fine] /
    FINE_SCALE), is fitted by ``_fit`` (per-slot cross-entropy, AdamW, cosine schedule; keys from
    ``config.seed``), and the standardisation is folded into its first layer afterwards. ``config`` is a
    policy's training config (a HeadFitConfig with ``seed`` and ``chunk_len``). info: the data hash of
    ``provenance`` (default obs) and the tokens, the example count, the action bounds, the initial / final
    training loss and the fitted network's loss on its first 512 examples."""
    tokens = np.asarray(actions_to_tokens(jnp.asarray(chunks), jnp.asarray(low), jnp.asarray(high), config.num_bins))
    mean, std = obs.mean(0), np.maximum(obs.std(0), 1e-3)
    x = np.concatenate([(obs - mean) / std, np.tanh(obs[:, list(fine)] / mlp.FINE_SCALE)], axis=1).astype(np.float32)
    num = x.shape[0]
    head = mlp.MLPConfig(obs_dim=int(x.shape[1]), hidden=config.hidden, slot_embed=config.slot_embed,
                         chunk_len=config.chunk_len, action_dim=int(low.shape[0]), num_bins=config.num_bins)
    key = jax.random.PRNGKey(config.seed)
    params = mlp.init(jax.random.fold_in(key, 2), head)
    params, losses = _fit(params, jnp.asarray(x), jnp.asarray(tokens), jnp.zeros(0, jnp.int32),
                          jax.random.fold_in(key, 3), config.steps, min(config.batch_size, num),
                          config.learning_rate, config.weight_decay)
    losses = np.asarray(losses)
    probe = slice(0, min(num, 512))  # the loss of the fitted network on its own inputs (first 512 examples)
    probe_loss = float(cross_entropy(params, jnp.asarray(x[probe]), jnp.asarray(tokens[probe])))
    params = fold_standardisation(params, jnp.asarray(mean), jnp.asarray(std))
    info = {"data_hash": data_hash(obs if provenance is None else provenance, tokens), "num_examples": int(num),
            "action_low": low.tolist(), "action_high": high.tolist(), "initial_loss": float(losses[:10].mean()),
            "final_loss": float(losses[-100:].mean()), "probe_loss": probe_loss}
    return make_policy(params, low, high, fine), info
