"""An analytic, pure-JAX tabletop pick-and-place world (the toy analogue of paper.md 4.1).

A 2-D table ``[-1, 1]^2`` holds a gripper (position, open/closed), one or two objects and one or
two receptacles. Low-level actions are ``(dx, dy, grip)`` in ``[-1, 1]``; ``grip > 0`` closes the
gripper. One call of :meth:`ToyWorld.step` executes a chunk of K = 8 low-level steps (an episode is
80 steps = 10 chunks, paper.md Table A1). Per low-level step, in this order:

1. reposition: at step ``reposition_step`` the target object jumps to a uniform position in the
   training object region (and is dropped if held) -- the ``mid_episode_reposition`` shift;
2. motion: ``g' = clip(g + v_max * (dx, dy) + sigma * eps)``, ``eps ~ N(0, I_2)``;
3. carrying: a held object follows the gripper; if the gripper stays closed it slips with
   probability ``slip_base + slip_speed * |(dx, dy)|^2`` (fast moves slip more); opening releases it;
   a released or slipped object that lands within ``receptacle_radius`` of a receptacle settles
   half-way to its centre (it "rests in it");
4. grasping: closing an open, empty gripper attempts to grasp the object whose grasp point (object
   position + an identity-dependent offset) is nearest; success has probability
   ``p_max * exp(-d^2 / (2 grasp_sigma^2))``;
5. pushing: a closed, empty gripper drags any object within ``push_radius`` of the segment it swept
   this step along by its displacement, so a resting object can be knocked out of its receptacle;
6. success: the target object is not held and lies within ``receptacle_radius`` of the target
   receptacle. Success is transient: it is lost when the object is picked up or pushed out.

``info["log_prob"]`` is the log density of every random variable the chunk realised (Gaussian
motion noise, the Bernoulli grasp/slip outcomes, the uniform reposition), so
``psmc.power_smc(..., target="full")`` works. The world is stateless: everything is in
:class:`ToyState`; the setting's numbers are array leaves of :class:`ToyWorld`, so all 16 settings
share one compiled program. The policy sees only :meth:`ToyWorld.observe`.
"""
from __future__ import annotations

import dataclasses
import typing
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from psmc.keys import check_key
from worldmodels.toy_settings import AXES, SETTINGS, SettingSpec, get_setting

__all__ = ["ToyState", "ToyWorld", "make_world", "SETTINGS", "AXES", "OBS_DIM", "OBS_LAYOUT"]

CHUNK_LEN = 8
EPISODE_STEPS = 80
ACTION_DIM = 3
MAX_OBJECTS = 2
MAX_RECEPTACLES = 2
FEAT = 4  # appearance / name embedding width

NUM_OBJECTS_TOTAL = 25      # 0-15 training objects, 16-24 held out
NUM_RECEPTACLES_TOTAL = 17  # 0 the plate, 1-16 held out
NUM_TABLES_TOTAL = 21       # 0-15 training tables, 16-20 held out
NUM_PHRASES_TOTAL = 32      # 0-15 training phrasings, 16-31 held out
NUM_PATTERNS = 16           # textures and noise patterns

# Regions (centre, half-width) of the training rectangles and the home pose.
OBJ_CENTRE, OBJ_HALF = (-0.3, 0.0), (0.3, 0.45)
REC_CENTRE, REC_HALF = (0.45, 0.0), (0.2, 0.45)
HOME, HOME_HALF = (-0.3, -0.85), 0.05
MIN_OBJECT_SEPARATION = 0.2
MIN_RECEPTACLE_SEPARATION = 0.25
NUM_CANDIDATES = 16  # rejection sampling with a fixed number of candidates (jittable)


def _layout() -> dict[str, slice]:
    names = [("gripper", 2), ("closed", 1), ("holding", 1)]
    for k in range(MAX_OBJECTS):
        names += [(f"obj{k}_present", 1), (f"obj{k}_pos", 2), (f"obj{k}_rel", 2), (f"obj{k}_appearance", FEAT)]
    for k in range(MAX_RECEPTACLES):
        names += [(f"rec{k}_present", 1), (f"rec{k}_pos", 2), (f"rec{k}_rel", 2), (f"rec{k}_appearance", FEAT)]
    names += [("instruction", 2 * FEAT), ("table", FEAT)]
    out, i = {}, 0
    for name, width in names:
        out[name] = slice(i, i + width)
        i += width
    return out


OBS_LAYOUT: dict[str, slice] = _layout()
OBS_DIM: int = max(s.stop for s in OBS_LAYOUT.values())  # 52


def _perception_scale() -> np.ndarray:
    """Per-feature amplitude of the dynamic-noise corruption (see toy_settings docstring)."""
    a = np.zeros(OBS_DIM, np.float32)
    for name, s in OBS_LAYOUT.items():
        if name == "instruction":
            a[s] = 0.0  # language, not pixels
        elif name.endswith(("pos", "rel")) or name == "gripper":
            a[s] = 0.05
        elif name.endswith("present") or name in ("closed", "holding"):
            a[s] = 0.5
        else:  # appearance features of objects, receptacles, table
            a[s] = 1.0
    return a


def _assets(seed: int = 20240601) -> dict[str, np.ndarray]:
    """The fixed identity tables (drawn once from a fixed seed; identical on every machine)."""
    rng = np.random.RandomState(seed)
    obj_appearance = rng.randn(NUM_OBJECTS_TOTAL, FEAT).astype(np.float32)
    shape_map = (rng.randn(FEAT, 2) / 2).astype(np.float32)
    return dict(
        obj_appearance=obj_appearance,
        obj_name=rng.randn(NUM_OBJECTS_TOTAL, FEAT).astype(np.float32),
        # the grasp point depends on the object's shape, i.e. on its appearance
        grasp_offset=(0.05 * np.tanh(obj_appearance @ shape_map)).astype(np.float32),
        rec_appearance=rng.randn(NUM_RECEPTACLES_TOTAL, FEAT).astype(np.float32),
        rec_name=rng.randn(NUM_RECEPTACLES_TOTAL, FEAT).astype(np.float32),
        table_appearance=rng.randn(NUM_TABLES_TOTAL, FEAT).astype(np.float32),
        phrase_maps=(np.eye(2 * FEAT)[None] + 0.5 * rng.randn(NUM_PHRASES_TOTAL, 2 * FEAT, 2 * FEAT) / np.sqrt(2 * FEAT)).astype(
            np.float32
        ),
        textures=rng.randn(NUM_PATTERNS, FEAT).astype(np.float32),
        noise_patterns=rng.randn(NUM_PATTERNS, OBS_DIM).astype(np.float32),
    )


class ToyState(NamedTuple):
    """Everything about one episode (a pytree; single-episode shapes shown).

    gripper float[2]; closed bool[]; held int32[] (slot of the held object, -1 none);
    obj_pos float[2, 2]; obj_present bool[2]; obj_id int32[2] (rows of the object tables);
    rec_pos float[2, 2]; rec_present bool[2]; rec_id int32[2]; target_obj int32[] and
    target_rec int32[] (slots named by the instruction); phrase_id int32[]; table_id int32[];
    t int32[] (low-level steps executed); obs_key uint32[2] (seeds the dynamic texture/noise
    patterns: pattern at step t is a function of (obs_key, t)).
    """

    gripper: jax.Array
    closed: jax.Array
    held: jax.Array
    obj_pos: jax.Array
    obj_present: jax.Array
    obj_id: jax.Array
    rec_pos: jax.Array
    rec_present: jax.Array
    rec_id: jax.Array
    target_obj: jax.Array
    target_rec: jax.Array
    phrase_id: jax.Array
    table_id: jax.Array
    t: jax.Array
    obs_key: jax.Array


def _uniform_in(key, centre, half, scale):
    """float[NUM_CANDIDATES, 2] candidates uniform in the rectangle centre +- half*scale."""
    cand = centre + half * scale * jax.random.uniform(key, (NUM_CANDIDATES, 2), minval=-1.0, maxval=1.0)
    return cand


def _pick_first(cand, ok):
    """The first candidate row where ok is True (the last row if none is)."""
    idx = jnp.where(jnp.any(ok), jnp.argmax(ok), cand.shape[0] - 1)
    return cand[idx]


def _sample_pair(key, centre, half, scale, min_sep):
    """Two positions in a (possibly enlarged) region, the second at least min_sep from the first."""
    k1, k2 = jax.random.split(key)
    centre, half = jnp.asarray(centre), jnp.asarray(half)
    outside = lambda c: jnp.any(jnp.abs(c - centre) > half, axis=-1) | (scale <= 1.0)
    c1 = _uniform_in(k1, centre, half, scale)
    p1 = _pick_first(c1, outside(c1))
    c2 = _uniform_in(k2, centre, half, scale)
    p2 = _pick_first(c2, outside(c2) & (jnp.linalg.norm(c2 - p1, axis=-1) >= min_sep))
    return jnp.stack([p1, p2])


def _sample_two_ids(key, first_range, second_range):
    """An id from first_range and a different id from second_range (ranges are int32[2] half-open)."""
    k1, k2 = jax.random.split(key)
    a = jax.random.randint(k1, (), first_range[0], first_range[1])
    cands = jax.random.randint(k2, (NUM_CANDIDATES,), second_range[0], second_range[1])
    ok = cands != a
    b = jnp.where(jnp.any(ok), cands[jnp.argmax(ok)], cands[0])
    return a, b


class ToyWorld(NamedTuple):
    """The toy world for one setting (a pytree: every field is an array leaf).

    Build it with :func:`make_world`. Fields: the fixed identity tables (see ``_assets``), the
    setting's numbers (see ``SettingSpec``) and the physical constants. Methods ``reset``,
    ``observe``, ``step`` are pure and jittable/vmappable; ``step`` implements the WorldModel
    protocol of API.md for chunks of ``chunk_len`` actions.
    """

    # identity tables
    obj_appearance: jax.Array
    obj_name: jax.Array
    grasp_offset: jax.Array
    rec_appearance: jax.Array
    rec_name: jax.Array
    table_appearance: jax.Array
    phrase_maps: jax.Array
    textures: jax.Array
    noise_patterns: jax.Array
    perception_scale: jax.Array
    # setting
    num_objects: jax.Array
    object_range: jax.Array
    num_receptacles: jax.Array
    target_receptacle_range: jax.Array
    distractor_receptacle_range: jax.Array
    random_target_slot: jax.Array
    table_range: jax.Array
    phrase_range: jax.Array
    texture_mix: jax.Array
    noise_mix: jax.Array
    position_scale: jax.Array
    robot_init_random: jax.Array
    reposition_step: jax.Array
    # physics
    v_max: jax.Array
    sigma_motion: jax.Array
    grasp_p_max: jax.Array
    grasp_sigma: jax.Array
    slip_base: jax.Array
    slip_speed: jax.Array
    receptacle_radius: jax.Array
    push_radius: jax.Array

    # ---- static sizes (Python ints as class attributes: never traced, not pytree leaves) ----
    chunk_len = CHUNK_LEN
    episode_steps = EPISODE_STEPS
    num_chunks = EPISODE_STEPS // CHUNK_LEN
    action_dim = ACTION_DIM
    obs_dim = OBS_DIM

    # ---- episodes ----
    def reset(self, key: jax.Array) -> ToyState:
        """A fresh episode of this setting (setting-specific randomisation). key: PRNG key."""
        check_key(key)
        ks = jax.random.split(key, 10)
        two_obj = self.num_objects >= 2
        two_rec = self.num_receptacles >= 2
        obj_pos = _sample_pair(ks[0], OBJ_CENTRE, OBJ_HALF, self.position_scale, MIN_OBJECT_SEPARATION)
        rec_pos = _sample_pair(ks[1], REC_CENTRE, REC_HALF, self.position_scale, MIN_RECEPTACLE_SEPARATION)
        tgt_obj_id, other_obj_id = _sample_two_ids(ks[2], self.object_range, self.object_range)
        tgt_rec_id, other_rec_id = _sample_two_ids(ks[3], self.target_receptacle_range, self.distractor_receptacle_range)
        swap_obj = two_obj & self.random_target_slot & jax.random.bernoulli(ks[4])
        swap_rec = two_rec & self.random_target_slot & jax.random.bernoulli(ks[5])
        obj_id = jnp.where(swap_obj, jnp.stack([other_obj_id, tgt_obj_id]), jnp.stack([tgt_obj_id, other_obj_id]))
        rec_id = jnp.where(swap_rec, jnp.stack([other_rec_id, tgt_rec_id]), jnp.stack([tgt_rec_id, other_rec_id]))
        home = jnp.asarray(HOME) + HOME_HALF * jax.random.uniform(ks[6], (2,), minval=-1.0, maxval=1.0)
        anywhere = jax.random.uniform(ks[6], (2,), minval=-0.9, maxval=0.9)
        gripper = jnp.where(self.robot_init_random, anywhere, home)
        closed = self.robot_init_random & jax.random.bernoulli(ks[7])
        table_id = jax.random.randint(ks[8], (), self.table_range[0], self.table_range[1])
        k_phrase, k_obs = jax.random.split(ks[9])
        phrase_id = jax.random.randint(k_phrase, (), self.phrase_range[0], self.phrase_range[1])
        return ToyState(
            gripper=gripper.astype(jnp.float32),
            closed=jnp.asarray(closed, bool),
            held=jnp.int32(-1),
            obj_pos=obj_pos.astype(jnp.float32),
            obj_present=jnp.stack([jnp.array(True), two_obj]),
            obj_id=obj_id.astype(jnp.int32),
            rec_pos=rec_pos.astype(jnp.float32),
            rec_present=jnp.stack([jnp.array(True), two_rec]),
            rec_id=rec_id.astype(jnp.int32),
            target_obj=swap_obj.astype(jnp.int32),
            target_rec=swap_rec.astype(jnp.int32),
            phrase_id=phrase_id.astype(jnp.int32),
            table_id=table_id.astype(jnp.int32),
            t=jnp.int32(0),
            obs_key=jax.random.key_data(k_obs) if jnp.issubdtype(k_obs.dtype, jax.dtypes.prng_key) else k_obs,
        )

    # ---- observation ----
    def clean_observation(self, state: ToyState) -> jax.Array:
        """float[OBS_DIM] feature vector before any vision corruption (layout: OBS_LAYOUT)."""
        g = state.gripper
        parts = [g, state.closed[None].astype(jnp.float32), (state.held >= 0)[None].astype(jnp.float32)]
        for k in range(MAX_OBJECTS):
            m = state.obj_present[k].astype(jnp.float32)
            p = state.obj_pos[k]
            parts += [m[None], m * p, m * (p - g), m * self.obj_appearance[state.obj_id[k]]]
        for k in range(MAX_RECEPTACLES):
            m = state.rec_present[k].astype(jnp.float32)
            p = state.rec_pos[k]
            parts += [m[None], m * p, m * (p - g), m * self.rec_appearance[state.rec_id[k]]]
        names = jnp.concatenate(
            [self.obj_name[state.obj_id[state.target_obj]], self.rec_name[state.rec_id[state.target_rec]]]
        )
        parts += [jnp.tanh(self.phrase_maps[state.phrase_id] @ names), self.table_appearance[state.table_id]]
        return jnp.concatenate(parts).astype(jnp.float32)

    def observe(self, state: ToyState) -> jax.Array:
        """float[OBS_DIM]: the policy's input at a boundary, with this setting's vision corruption.

        Dynamic texture: object appearance f' = (1 - texture_mix) f + texture_mix * texture_k,
        one texture per object slot; dynamic noise: x' = x + noise_mix * perception_scale * n_k.
        The pattern indices k are drawn from (obs_key, t), so they change every observation.
        """
        x = self.clean_observation(state)
        key = jax.random.fold_in(jax.random.wrap_key_data(state.obs_key), state.t)
        k_tex, k_noise = jax.random.split(key)
        tex_idx = jax.random.randint(k_tex, (MAX_OBJECTS,), 0, NUM_PATTERNS)
        for k in range(MAX_OBJECTS):
            s = OBS_LAYOUT[f"obj{k}_appearance"]
            m = state.obj_present[k].astype(jnp.float32)
            mixed = (1.0 - self.texture_mix) * x[s] + self.texture_mix * m * self.textures[tex_idx[k]]
            x = x.at[s].set(mixed)
        noise_idx = jax.random.randint(k_noise, (), 0, NUM_PATTERNS)
        return x + self.noise_mix * self.perception_scale * self.noise_patterns[noise_idx]

    # ---- dynamics ----
    def success(self, state: ToyState) -> jax.Array:
        """bool[]: the target object rests (not held) within receptacle_radius of the target receptacle."""
        d = jnp.linalg.norm(state.obj_pos[state.target_obj] - state.rec_pos[state.target_rec])
        return (state.held != state.target_obj) & (d < self.receptacle_radius)

    def step_once(self, state: ToyState, action: jax.Array, key: jax.Array) -> tuple[ToyState, jax.Array, jax.Array]:
        """One low-level step. action float[3] in [-1, 1] (clipped). Returns (state', success bool[],
        log_prob float[]) where log_prob is the log density of this step's realised randomness."""
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        k_rep, k_motion, k_grasp, k_slip = jax.random.split(key, 4)
        obj_pos, held = state.obj_pos, state.held

        # 1. mid-episode reposition of the target object
        do_rep = state.t == self.reposition_step
        new_pos = jnp.asarray(OBJ_CENTRE) + jnp.asarray(OBJ_HALF) * jax.random.uniform(k_rep, (2,), minval=-1.0, maxval=1.0)
        obj_pos = jnp.where(do_rep, obj_pos.at[state.target_obj].set(new_pos), obj_pos)
        held = jnp.where(do_rep & (held == state.target_obj), -1, held)
        lp = jnp.where(do_rep, -jnp.log(4.0 * OBJ_HALF[0] * OBJ_HALF[1]), 0.0)

        # 2. gripper motion with Gaussian noise
        eps = jax.random.normal(k_motion, (2,))
        disp = self.v_max * a[:2] + self.sigma_motion * eps
        g = jnp.clip(state.gripper + disp, -1.0, 1.0)
        lp += jnp.sum(-0.5 * eps**2 - 0.5 * jnp.log(2 * jnp.pi) - jnp.log(self.sigma_motion))

        close_cmd = a[2] > 0.0
        holding = held >= 0
        hidx = jnp.maximum(held, 0)
        offsets = self.grasp_offset[state.obj_id]  # float[2, 2]

        # 3. carrying, slipping, releasing
        obj_pos = jnp.where(holding, obj_pos.at[hidx].set(g - offsets[hidx]), obj_pos)
        carrying = holding & close_cmd
        p_slip = jnp.clip(self.slip_base + self.slip_speed * jnp.sum(a[:2] ** 2), 1e-6, 1.0 - 1e-6)
        slip = carrying & (jax.random.uniform(k_slip) < p_slip)
        lp += jnp.where(carrying, jnp.where(slip, jnp.log(p_slip), jnp.log1p(-p_slip)), 0.0)
        dropped = holding & (slip | ~close_cmd)
        drop_pos = obj_pos[hidx]
        d_rec = jnp.linalg.norm(state.rec_pos - drop_pos, axis=-1)
        d_rec = jnp.where(state.rec_present, d_rec, jnp.inf)
        r_near = jnp.argmin(d_rec)
        settle = dropped & (d_rec[r_near] < self.receptacle_radius)
        settled = 0.5 * (drop_pos + state.rec_pos[r_near])
        obj_pos = jnp.where(settle, obj_pos.at[hidx].set(settled), obj_pos)
        held = jnp.where(dropped, -1, held)

        # 4. grasp attempt on closing an open, empty gripper
        attempt = ~holding & close_cmd & ~state.closed
        d2 = jnp.sum((g - (obj_pos + offsets)) ** 2, axis=-1)
        d2 = jnp.where(state.obj_present, d2, jnp.inf)
        nearest = jnp.argmin(d2)
        log_p = jnp.log(self.grasp_p_max) - d2[nearest] / (2.0 * self.grasp_sigma**2)
        log_p = jnp.maximum(log_p, -80.0)
        got = attempt & (jnp.log(jax.random.uniform(k_grasp, minval=1e-38)) < log_p)
        lp += jnp.where(attempt, jnp.where(got, log_p, jnp.log1p(-jnp.exp(log_p))), 0.0)
        held = jnp.where(got, nearest.astype(jnp.int32), held)

        # 5. a closed, empty gripper pushes nearby objects along
        pushing = close_cmd & (held < 0)
        seg = g - state.gripper  # swept segment of this step: the gripper cannot pass through objects
        u = jnp.clip(((obj_pos - state.gripper) @ seg) / jnp.maximum(seg @ seg, 1e-12), 0.0, 1.0)
        closest = state.gripper + u[:, None] * seg
        near = jnp.linalg.norm(obj_pos - closest, axis=-1) < self.push_radius
        pushed = pushing & near & state.obj_present
        obj_pos = jnp.clip(jnp.where(pushed[:, None], obj_pos + disp, obj_pos), -1.0, 1.0)

        new = state._replace(
            gripper=g, closed=close_cmd, held=held.astype(jnp.int32), obj_pos=obj_pos, t=state.t + 1
        )
        return new, self.success(new), lp

    def step(self, state: ToyState, actions: jax.Array, key: jax.Array) -> tuple[ToyState, dict]:
        """Roll one chunk (WorldModel protocol). actions float[chunk_len, 3]; key: PRNG key.

        Returns (state after chunk_len steps, {"success": bool[chunk_len], "log_prob": float[]}).
        """
        actions = jnp.asarray(actions, jnp.float32)
        if actions.shape != (CHUNK_LEN, ACTION_DIM):
            raise ValueError(f"actions: expected shape ({CHUNK_LEN}, {ACTION_DIM}), got {actions.shape}")
        keys = jax.random.split(key, CHUNK_LEN)

        def body(s, inp):
            a, k = inp
            s, ok, lp = self.step_once(s, a, k)
            return s, (ok, lp)

        state, (ok, lp) = jax.lax.scan(body, state, (actions, keys))
        return state, {"success": ok, "log_prob": jnp.sum(lp)}


# Calibrated on the training setting only: noise small enough that a 10-chunk plan imagined from
# the true state stays a useful open-loop plan (the paper executes P = 10 chunks between replans),
# while grasp success still depends on alignment and slipping on carrying speed.
PHYSICS = dict(
    v_max=0.1,
    sigma_motion=0.002,
    grasp_p_max=0.97,
    grasp_sigma=0.03,
    slip_base=0.0005,
    slip_speed=0.01,
    receptacle_radius=0.08,
    push_radius=0.04,
)


def _setting_leaves(spec: SettingSpec) -> dict:
    """The setting's numbers as ToyWorld leaves, by their declared type: bool as bool[], float as
    float32[], int and index ranges as int32 (``axis`` and ``description`` are not leaves)."""
    types = typing.get_type_hints(SettingSpec)
    dtype = {bool: jnp.bool_, float: jnp.float32}
    return {f.name: jnp.asarray(getattr(spec, f.name), dtype.get(types[f.name], jnp.int32))
            for f in dataclasses.fields(SettingSpec) if f.name not in ("axis", "description")}


def world_from_spec(spec: SettingSpec, **physics) -> ToyWorld:
    """A ToyWorld for a SettingSpec; keyword overrides of PHYSICS (e.g. sigma_motion=0.0) for tests."""
    unknown = set(physics) - set(PHYSICS)
    if unknown:
        raise ValueError(f"physics: unknown constants {sorted(unknown)}; expected some of {sorted(PHYSICS)}")
    assets = {k: jnp.asarray(v) for k, v in _assets().items()}
    return ToyWorld(
        **assets,
        perception_scale=jnp.asarray(_perception_scale(), jnp.float32),
        **_setting_leaves(spec),
        **{k: jnp.asarray(physics.get(k, v), jnp.float32) for k, v in PHYSICS.items()},
    )


def make_world(setting: str = "training", **physics) -> ToyWorld:
    """The ToyWorld of a named setting (one of SETTINGS); ValueError naming ``setting`` otherwise."""
    return world_from_spec(get_setting(setting), **physics)
