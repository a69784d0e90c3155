"""A learned world model of the toy world: plan in a model trained from data, act in the real world.

paper.md's planners imagine futures in the true simulator (section 3.2, "world model"); its
conclusion names what real deployment needs instead: a world model learned from logged data.
:class:`LearnedWorld` is that model for ``worldmodels.toy``. It implements the WorldModel protocol
(``observe(state)``, ``step(state, actions, key) -> (state, info)``), so ``psmc.power_smc`` and
``psmc.mh_plan`` plan in it unchanged, and it steps the benchmark's state, a
``worldmodels.clone.CloneState(inner=ToyState, rng)`` (or a bare ``ToyState``), returning the same
pytree structure.

**One chunk, one prediction.** The model maps a boundary state and a chunk of K = 8 actions
float[8, 3] to the next boundary state, the K per-step success flags and the chunk's grasp /
release events, in three stages (object-centric: every object slot goes through the same weights,
so a scene with two objects runs through a model that saw one):

1. *events and gripper*: a categorical over who is held after the chunk (nobody, object 0,
   object 1; logits from a global net for "nobody" and a per-object net for each present object),
   which covers grasps that succeed or fail and carried objects that slip or are released; a
   diagonal Gaussian over the gripper's displacement; the closed flag (predicted, logit > 0);
2. *objects* (given the sampled holder and gripper displacement): the held object's position is a
   Gaussian around the imagined gripper (its grasp offset is learned from its appearance); any
   other object either stays exactly where it is (a learned Bernoulli: most objects do not move in
   a chunk) or moves by a Gaussian displacement (a release, a push);
3. *success*: K per-step success logits of the target object from a success detector that sees only
   the object's imagined position before/after relative to the target receptacle, whether it was
   held before/after, and the chunk's grip commands (so imagined success follows the imagined
   object, wherever the gripper is).

``step`` samples the holder, the stays-put flags and the Gaussians (positions clipped to the
table), and the success flags as ``sigmoid(logit_k) > u`` with one uniform ``u`` per chunk (so the
flags of a chunk are coherent: a later step with a higher probability is never unsuccessful when an
earlier one is successful). All randomness comes from the ``key`` argument (the planner's key:
fresh per particle and chunk); the carried stream ``CloneState.rng`` passes through untouched, as
in ``worldmodels.clone.ResampledWorld`` (a learned model cannot replay the environment's noise).
``info = {"success": bool[8], "log_prob": float[], "grasp": bool[], "release": bool[]}``:
``log_prob`` is the log density of the model's sampled holder, stays-put flags and Gaussians (so
``target="full"`` works in the model too); ``grasp`` / ``release`` are the predicted events (empty
-> holding, holding -> empty).

**What it reads of the true state** (``global_features``, ``object_features``): gripper position
and closed flag; per object slot: present flag, whether it is held, position, position relative to
the gripper and to the target receptacle, and its appearance (4 features, the toy world's
appearance table at the slot's object id: the grasp point depends on the object's shape, which the
model must learn from how it looks); and the 24 actions. Inputs that are constant in the training
setting (which slot is the target, a second object or receptacle) are not read: the data cannot
teach what they do. It does not read the setting, the physics constants, the time step (so it
cannot know of a scheduled event such as ``mid_episode_reposition``), the grasp offsets or the
random stream.

**What it predicts** (the dynamic part of ``ToyState``): ``gripper``, ``closed``, ``held``,
``obj_pos`` (present slots; absent slots are copied). **What it copies from the true state** (the
static scene layout and appearance): ``obj_present``, ``obj_id``, ``rec_pos``, ``rec_present``,
``rec_id``, ``target_obj``, ``target_rec``, ``phrase_id``, ``table_id``, ``obs_key``; the clock
``t`` advances by K (a clock, not physics). ``observe`` is ``ToyWorld.observe`` of the setting's
world on the predicted state (the policy sees an imagined state through the setting's camera,
corruptions included).

Weights come from ``worldmodels.learned.train`` (optax, data of ``worldmodels.learned.data``);
quality per setting from ``worldmodels.learned.quality``.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from worldmodels.clone import CloneState
from worldmodels.toy import ACTION_DIM, CHUNK_LEN, FEAT, MAX_OBJECTS, ToyState

Array = jax.Array

GLOBAL_DIM = 3 + CHUNK_LEN * ACTION_DIM       # gripper(2), closed, actions(K*3)
OBJECT_DIM = 8 + FEAT                          # per object slot, see object_features
EVENT_IN = GLOBAL_DIM + OBJECT_DIM             # per-object event net input
OBJECT_IN = EVENT_IN + 1 + 2                   # + sampled "this slot is held" + gripper move
SUCCESS_IN = 2 + 2 + 1 + 1 + CHUNK_LEN         # see success_features
GLOBAL_OUT = 2 + 2 + 1 + 1                     # gripper mean, log std; closed logit; "nobody held" logit
OBJECT_OUT = 2 + 2 + 1                         # offset mean, log std; "stays put" logit
LOG_STD_MIN, LOG_STD_MAX = -6.0, 1.0           # in units of the data's displacement scale
STILL = 1e-6                                   # an object that moved less than this stayed put


class LearnedParams(NamedTuple):
    """The model's parameters (a pytree).

    weights: dict of the four MLPs' layers ("global/w0", "global/b0", ..., "event/...",
    "object/...", "success/..."), trained; gripper_scale, obj_scale: float[2], the per-axis std of
    the gripper's displacements and of the objects' Gaussian targets (see :func:`object_base`) in
    the training data (predictions are in these units; fixed at training, never trained)."""

    weights: dict
    gripper_scale: Array
    obj_scale: Array


NETS = {"global": (GLOBAL_DIM, GLOBAL_OUT), "event": (EVENT_IN, 1), "object": (OBJECT_IN, OBJECT_OUT),
        "success": (SUCCESS_IN, CHUNK_LEN)}


def init_params(key: Array, hidden: int = 128, layers: int = 2) -> LearnedParams:
    """Random weights for ``layers`` hidden GELU layers of width ``hidden`` per net; unit scales."""
    if not isinstance(hidden, int) or hidden < 1:
        raise ValueError(f"hidden: expected a positive int, got {hidden!r}")
    if not isinstance(layers, int) or layers < 1:
        raise ValueError(f"layers: expected a positive int, got {layers!r}")
    weights = {}
    for i, (name, (d_in, d_out)) in enumerate(NETS.items()):
        sizes = [d_in] + [hidden] * layers + [d_out]
        keys = jax.random.split(jax.random.fold_in(key, i), len(sizes) - 1)
        for j, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            last = j == len(sizes) - 2
            scale = 0.1 if last else 1.0  # small read-out: start near "nothing moves"
            weights[f"{name}/w{j}"] = scale * jax.random.normal(keys[j], (a, b), jnp.float32) / jnp.sqrt(a)
            weights[f"{name}/b{j}"] = jnp.zeros(b, jnp.float32)
    return LearnedParams(weights, jnp.ones(2, jnp.float32), jnp.ones(2, jnp.float32))


def mlp(weights: dict, name: str, x: Array) -> Array:
    """The net ``name`` on one input float[d_in] -> float[d_out] (GELU hidden layers)."""
    n = sum(1 for k in weights if k.startswith(f"{name}/w"))
    for j in range(n):
        x = x @ weights[f"{name}/w{j}"] + weights[f"{name}/b{j}"]
        if j < n - 1:
            x = jax.nn.gelu(x)
    return x


# -- what the model reads ------------------------------------------------------------------------

def global_features(state: ToyState, actions: Array) -> Array:
    """float[GLOBAL_DIM]: gripper float[2], closed, the chunk's actions flattened."""
    return jnp.concatenate([state.gripper, state.closed[None].astype(jnp.float32),
                            jnp.clip(actions, -1.0, 1.0).reshape(-1)]).astype(jnp.float32)


def object_features(appearance: Array, state: ToyState) -> Array:
    """float[MAX_OBJECTS, OBJECT_DIM]: per object slot [present, held, pos(2), pos - gripper(2),
    pos - target receptacle(2), appearance(FEAT)], zero for an absent slot. appearance:
    float[num_objects_total, FEAT] (the toy world's ``obj_appearance`` table, read at the slot's
    ``obj_id``).

    Inputs that are constant in the training setting are left out, because its data cannot say what
    they do: whether a slot is the instructed target (the one object always is), whether another
    object is held, and a second receptacle (never present)."""
    g = state.gripper
    target_rec = state.rec_pos[state.target_rec]
    rows = []
    for k in range(MAX_OBJECTS):
        p = state.obj_pos[k]
        m = state.obj_present[k].astype(jnp.float32)
        row = jnp.concatenate([
            jnp.ones(1), (state.held == k)[None].astype(jnp.float32),
            p, p - g, p - target_rec, appearance[state.obj_id[k]],
        ])
        rows.append(m * row)
    return jnp.stack(rows).astype(jnp.float32)


# -- the two stages --------------------------------------------------------------------------------

class StageOne(NamedTuple):
    """Distributions of stage 1 for one chunk: holder_logits float[1 + MAX_OBJECTS] (nobody, slot
    0, slot 1; -inf for absent slots), gripper_mean / gripper_log_std float[2] (scaled units),
    closed_logit float[]."""

    holder_logits: Array
    gripper_mean: Array
    gripper_log_std: Array
    closed_logit: Array


class StageTwo(NamedTuple):
    """Distributions of stage 2 given the holder and gripper move, per object slot: obj_mean /
    obj_log_std float[MAX_OBJECTS, 2] (scaled units, relative to :func:`object_base`), stay_logit
    float[MAX_OBJECTS] (a slot not held after the chunk stays exactly where it was)."""

    obj_mean: Array
    obj_log_std: Array
    stay_logit: Array


def stage_one(params: LearnedParams, appearance: Array, state: ToyState, actions: Array) -> StageOne:
    gf = global_features(state, actions)
    of = object_features(appearance, state)
    out = mlp(params.weights, "global", gf)
    obj_logit = jax.vmap(lambda o: mlp(params.weights, "event", jnp.concatenate([gf, o]))[0])(of)
    obj_logit = jnp.where(state.obj_present, obj_logit, -jnp.inf)
    return StageOne(jnp.concatenate([out[5:6], obj_logit]), out[0:2],
                    jnp.clip(out[2:4], LOG_STD_MIN, LOG_STD_MAX), out[4])


def stage_two(params: LearnedParams, appearance: Array, state: ToyState, actions: Array, holder: Array,
              gripper_move: Array) -> StageTwo:
    """holder int32[] in {-1, 0, 1} (after the chunk); gripper_move float[2] (scaled units)."""
    gf = global_features(state, actions)
    of = object_features(appearance, state)
    flags = (holder == jnp.arange(MAX_OBJECTS)).astype(jnp.float32)[:, None]
    inputs = jnp.concatenate([jnp.broadcast_to(gf, (MAX_OBJECTS, GLOBAL_DIM)), of, flags,
                              jnp.broadcast_to(gripper_move, (MAX_OBJECTS, 2))], axis=-1)
    out = jax.vmap(lambda x: mlp(params.weights, "object", x))(inputs)
    return StageTwo(out[:, 0:2], jnp.clip(out[:, 2:4], LOG_STD_MIN, LOG_STD_MAX), out[:, 4])


def object_base(state: ToyState, holder: Array, gripper: Array) -> Array:
    """float[MAX_OBJECTS, 2]: what an object's Gaussian is centred on: the gripper after the chunk
    for the slot held after it (a held object is carried: its offset from the gripper is learned from
    its appearance), else the object's own position (its displacement is learned)."""
    held = (holder == jnp.arange(MAX_OBJECTS))[:, None]
    return jnp.where(held, gripper[None, :], state.obj_pos)


def success_features(state: ToyState, actions: Array, holder: Array, obj_pos_next: Array) -> Array:
    """float[MAX_OBJECTS, SUCCESS_IN] (stage 3, a success detector on the imagined chunk): per slot
    its position after and before the chunk relative to the target receptacle, whether it was held
    before and after, and the chunk's K grip commands. Local on purpose: success is about where the
    object ends up and when the gripper lets go, not about where the gripper is."""
    target_rec = state.rec_pos[state.target_rec]
    slots = jnp.arange(MAX_OBJECTS)
    return jnp.concatenate([
        obj_pos_next - target_rec, state.obj_pos - target_rec,
        (state.held == slots)[:, None].astype(jnp.float32), (holder == slots)[:, None].astype(jnp.float32),
        jnp.broadcast_to(jnp.clip(actions[:, 2], -1.0, 1.0), (MAX_OBJECTS, CHUNK_LEN)),
    ], axis=-1).astype(jnp.float32)


def success_logits(params: LearnedParams, state: ToyState, actions: Array, holder: Array, obj_pos_next: Array) -> Array:
    """float[K]: per-step success logits of the target slot (stage 3)."""
    x = success_features(state, actions, holder, obj_pos_next)[state.target_obj]
    return mlp(params.weights, "success", x)


def gaussian_log_density(z: Array, log_std: Array) -> Array:
    """Sum of log N(z; 0, 1) over the last axis minus sum(log_std) (density of mean + std * z)."""
    return jnp.sum(-0.5 * z**2 - 0.5 * jnp.log(2 * jnp.pi) - log_std, axis=-1)


def predict(params: LearnedParams, appearance: Array, state: ToyState, actions: Array, key: Array | None):
    """One chunk from a bare ToyState: (next ToyState, info). ``key=None`` gives the mode (most
    likely holder, mean displacements, success where the logit is > 0); else a sample (see the
    module docstring). actions float[K, 3]."""
    actions = jnp.asarray(actions, jnp.float32)
    if actions.shape != (CHUNK_LEN, ACTION_DIM):
        raise ValueError(f"actions: expected shape ({CHUNK_LEN}, {ACTION_DIM}), got {actions.shape}")
    one = stage_one(params, appearance, state, actions)
    if key is None:
        holder_index = jnp.argmax(one.holder_logits)
        z_g = jnp.zeros(2)
        z_o = jnp.zeros((MAX_OBJECTS, 2))
        u = jnp.float32(0.5)
        u_stay = None
    else:
        k_held, k_grip, k_obj, k_flag, k_stay = jax.random.split(key, 5)
        holder_index = jax.random.categorical(k_held, one.holder_logits)
        z_g = jax.random.normal(k_grip, (2,))
        z_o = jax.random.normal(k_obj, (MAX_OBJECTS, 2))
        u = jax.random.uniform(k_flag)
        u_stay = jax.random.uniform(k_stay, (MAX_OBJECTS,), minval=1e-38)
    holder = (holder_index - 1).astype(jnp.int32)
    move = one.gripper_mean + jnp.exp(one.gripper_log_std) * z_g
    gripper = jnp.clip(state.gripper + params.gripper_scale * move, -1.0, 1.0)
    two = stage_two(params, appearance, state, actions, holder, move)
    held_after = holder == jnp.arange(MAX_OBJECTS)
    log_stay = jax.nn.log_sigmoid(two.stay_logit)
    log_move = jax.nn.log_sigmoid(-two.stay_logit)
    stays = ~held_after & ((two.stay_logit > 0) if key is None else (jnp.log(u_stay) < log_stay))
    gauss = object_base(state, holder, gripper) + params.obj_scale * (two.obj_mean + jnp.exp(two.obj_log_std) * z_o)
    obj_pos = jnp.where((state.obj_present & ~stays)[:, None], jnp.clip(gauss, -1.0, 1.0), state.obj_pos)
    success = jax.nn.sigmoid(success_logits(params, state, actions, holder, obj_pos)) > u
    obj_lp = jnp.where(stays, log_stay, jnp.where(held_after, 0.0, log_move)
                       + gaussian_log_density(z_o, two.obj_log_std + jnp.log(params.obj_scale)))
    log_prob = (jax.nn.log_softmax(one.holder_logits)[holder_index]
                + gaussian_log_density(z_g, one.gripper_log_std + jnp.log(params.gripper_scale))
                + jnp.sum(jnp.where(state.obj_present, obj_lp, 0.0)))
    new = state._replace(gripper=gripper.astype(jnp.float32), closed=one.closed_logit > 0, held=holder,
                         obj_pos=obj_pos.astype(jnp.float32), t=state.t + CHUNK_LEN)
    info = {"success": success, "log_prob": log_prob,
            "grasp": (state.held < 0) & (holder >= 0), "release": (state.held >= 0) & (holder < 0)}
    return new, info


class LearnedWorld(NamedTuple):
    """The learned toy world model for one setting (a pytree; WorldModel protocol).

    params: :class:`LearnedParams` (trained by ``worldmodels.learned.train``); world: the setting's
    ``ToyWorld``, used for ``observe`` and for its object appearance table (static scene
    appearance), never for dynamics. Steps a ``CloneState(inner=ToyState, rng)`` (the benchmark's
    state; ``rng`` passes through) or a bare ``ToyState``, returning the same structure.
    """

    params: LearnedParams
    world: Any

    @property
    def chunk_len(self) -> int:
        return CHUNK_LEN

    @property
    def episode_steps(self) -> int:
        return self.world.episode_steps

    @property
    def num_chunks(self) -> int:
        return self.world.num_chunks

    def observe(self, state: Any) -> Array:
        """float[OBS_DIM]: ``ToyWorld.observe`` of the (imagined) inner state."""
        return self.world.observe(state.inner if isinstance(state, CloneState) else state)

    def step(self, state: Any, actions: Array, key: Array) -> tuple[Any, dict]:
        """One imagined chunk (actions float[K, 3]) sampled with ``key``; see the module docstring."""
        if isinstance(state, CloneState):
            inner, info = predict(self.params, self.world.obj_appearance, state.inner, actions, key)
            return CloneState(inner, state.rng), info
        return predict(self.params, self.world.obj_appearance, state, actions, key)

    def mode(self, state: Any, actions: Array) -> tuple[Any, dict]:
        """The most likely next state (no sampling), same structure as ``step``."""
        if isinstance(state, CloneState):
            inner, info = predict(self.params, self.world.obj_appearance, state.inner, actions, None)
            return CloneState(inner, state.rng), info
        return predict(self.params, self.world.obj_appearance, state, actions, None)
