"""Host side of the Meta-World bridge: one Meta-World v3 env (MT1, goal visible), restored from and
read into flat arrays exactly (this module imports mujoco and metaworld; the JAX side does not).

A particle's *record* (numpy, leading particle axis in a batch):

    sim:    float64[D]   everything a step or an observation reads, in three parts (``SimLayout``):
                         1. ``mj_getState(mjSTATE_INTEGRATION)``: time, qpos, qvel, act, warm start
                            (qacc_warmstart), ctrl, applied forces, eq_active, mocap pose, userdata;
                         2. the MjModel fields an episode may change (``model_fields``: what Meta-World's
                            ``reset_model`` writes, e.g. the drawer's ``body_pos`` and the goal
                            ``site_pos``, what the dynamics settings write, the object's mass, friction
                            and contact priority, and what ``mj_setConst`` derives from them, plus
                            ``model.stat``);
                         3. every numeric Python attribute of the env (``py_attrs``: ``_prev_obs`` (the
                            frame stack), ``curr_path_length``, ``_target_pos``, ``obj_init_pos``,
                            ``init_tcp``, ``init_left_pad``/``init_right_pad``, ``hand_init_pos``,
                            ``_last_stable_obs``, ``_did_see_sim_exception``, ``_partially_observable``,
                            task caches such as ``maxPlacingDist``/``objHeight``, ...).
    script: float32[2]   the episode's scheduled event: [reposition_step (-1: none), reposition_min_dist]
    obs:    float32[39]  the observation at this state (a cache; Meta-World's own ``_get_obs``)

Restores are exact: a restored record steps bit for bit like the original, whatever the env
simulated before (tests/worldmodels/test_metaworld_exactness.py).

Settings are applied at reset from the episode seed (``reset(seed, setting)``), the mid-episode
reposition inside ``step`` from the script and the chunk's candidate draw ``event_u``.
"""
from __future__ import annotations

import dataclasses
import functools
import os
import warnings
from typing import NamedTuple

import numpy as np

# ---- settings (physical descriptions; docs/metaworld.md) ---------------------------------------------
SETTINGS = ("training", "unseen_position", "unseen_robot_init", "mid_episode_reposition", "heavy_object",
            "slippery_object")
AXES = {"training": ["training"],
        "execution": ["unseen_position", "unseen_robot_init", "mid_episode_reposition"],
        "dynamics": ["heavy_object", "slippery_object"]}
OOD_MARGIN = 0.5          # unseen positions: up to half the training range beyond each edge, never inside it
ROBOT_INIT_XY = 0.10      # unseen robot start: hand start moved by U[-0.1, 0.1] m in x and y ...
ROBOT_INIT_Z = 0.05       # ... and U[-0.05, 0.05] m in z (training: Meta-World's fixed hand_init_pos)
REPOSITION_STEP = 12      # the object is moved just before low-level step 12 (inside chunk 1 of 8 steps)
REPOSITION_MIN_DIST = 0.05  # m: the new position (training range) is at least 5 cm from the old one
REPOSITION_TRIES = 16     # candidates drawn per chunk (the first far enough is used)
HEAVY_FACTOR = 4.0        # heavy object: 4x the mass and inertia (pick-place's 0.75 kg puck -> 3 kg)
SLIPPERY_FRICTION = 0.05  # slippery object: PTFE-like sliding friction (Meta-World's object: 1.0), and
#                           the object's geoms get contact priority so this friction governs its contacts
#                           (MuJoCo otherwise takes the max of the two geoms': the pads' 2.0)
SCRIPT_DIM = 2
OBS_DIM = 39
ACT_DIM = 4
MAX_PATH = 10**6          # Meta-World refuses steps past max_path_length (500); imagined rollouts may pass it

_BASE_MODEL_FIELDS = ("body_pos", "body_quat", "body_mass", "body_inertia", "geom_friction", "geom_priority",
                      "site_pos", "site_quat")
_STAT_FIELDS = ("meaninertia", "meanmass", "meansize", "extent", "center")
_SKIP_ATTRS = frozenset({"_np_random_seed"})


class Field(NamedTuple):
    name: str
    shape: tuple
    dtype: str       # numpy dtype name; python scalars: "bool", "int", "float"
    start: int
    stop: int


class SimLayout(NamedTuple):
    """Where each part lives in ``sim`` float64[D] (probed from a live env; static, hashable)."""

    task: str
    mj_size: int
    model_fields: tuple   # Field, ... (MjModel arrays; "stat.<name>" for model.stat)
    py_attrs: tuple       # Field, ...
    aliases: tuple        # (name, field, start, shape): attributes that are views into MjData arrays
    #                       (Meta-World's get_body_com returns one: init_left_pad / init_right_pad track
    #                       the live pads); not state, re-bound to the same view on restore
    size: int
    main_body: int        # the object the settings change (the body of the model's last joint)
    free_qpos: int        # qpos address of the object's free joint (-1: the task has none)
    free_qvel: int
    object_low: tuple     # xy training range of the object (its reset box), for the reposition
    object_high: tuple

    @property
    def has_free_object(self) -> bool:
        return self.free_qpos >= 0


def _is_num(v) -> bool:
    if isinstance(v, (bool, int, float, np.bool_, np.integer, np.floating)):
        return True
    return isinstance(v, np.ndarray) and v.dtype.kind in "biuf"


def _kind(v) -> tuple[tuple, str]:
    if isinstance(v, (bool, np.bool_)) and not isinstance(v, np.ndarray):
        return (), "bool"
    if isinstance(v, (int, np.integer)) and not isinstance(v, np.ndarray):
        return (), "int"
    if isinstance(v, (float, np.floating)) and not isinstance(v, np.ndarray):
        return (), "float" if isinstance(v, float) and not isinstance(v, np.floating) else np.dtype(type(v)).name
    return tuple(v.shape), v.dtype.name


def make_env(task: str):
    """A Meta-World v3 env of ``task`` set to its first MT1 training task (goal visible), headless."""
    import metaworld
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    if task not in ALL_V3_ENVIRONMENTS:
        raise ValueError(f"task: unknown Meta-World v3 task {task!r}; known: {sorted(ALL_V3_ENVIRONMENTS)}")
    mt1 = metaworld.MT1(task, seed=0)
    env = mt1.train_classes[task]()
    env.set_task(mt1.train_tasks[0])
    env.max_path_length = MAX_PATH
    env._freeze_rand_vec = False   # the episode's positions come from its seed (below), as MT1 draws its tasks
    env.seeded_rand_vec = True
    return env


def _dist(obs, env) -> float:
    return float(np.linalg.norm(obs[4:7] - env._target_pos))


# Meta-World's own success criteria (reward_function_version "v2"), without the reward computation
# they come with: the line of each task's evaluate_state/compute_reward that sets info["success"].
# Planners read only success; tests/worldmodels/test_metaworld_bridge.py checks these flags equal
# evaluate_state's on rollouts of every listed task.
SUCCESS_ONLY = {
    "pick-place-v3": lambda obs, env: float(_dist(obs, env) <= 0.07),
    "push-v3": lambda obs, env: float(_dist(obs, env) <= env.TARGET_RADIUS),
    "drawer-open-v3": lambda obs, env: float(_dist(obs, env) <= 0.03),
    "button-press-topdown-v3": lambda obs, env: float(abs(env._target_pos[2] - obs[6]) <= 0.024),
}


class MetaWorldSim:
    """One Meta-World env of ``task``; every op of the shared executors (worldmodels.executors).

    ``rewards=False`` (what the planners use): for the tasks in :data:`SUCCESS_ONLY` the env's
    ``evaluate_state`` is replaced by its success criterion alone (reward 0); other tasks always run
    Meta-World's full ``evaluate_state``.
    """

    def __init__(self, task: str, seed: int = 0, warm_start: bool = True, restore_py: bool = True,
                 rewards: bool = True):
        import mujoco

        self._mj = mujoco
        self.task = task
        self.env = make_env(task)
        m = self.env.model
        # the restore mask: the full integration state (planted bug for the tests: warm start dropped)
        self.spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.warm_start = warm_start
        self.restore_py = restore_py  # planted bug for the tests: Python-side attributes not restored
        # the object the settings act on: the body of the first free joint (the manipulated object:
        # pick-place's puck, basketball's ball); tasks without one: the body of the last joint (the
        # drawer's slide, the button's)
        frees = [j for j in range(m.njnt) if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE)]
        self._obj_joint = frees[0] if frees else m.njnt - 1
        body = int(m.jnt_bodyid[self._obj_joint])
        free = bool(frees)
        space = self.env._random_reset_space
        self._pristine = self._model_arrays()  # every numeric MjModel array as built: what each reset starts from
        self._pristine_stat = {n: np.array(getattr(m.stat, n), copy=True) for n in _STAT_FIELDS}
        self.main_body = body
        sub = [b for b in range(m.nbody) if self._below(m, b, body)]  # the object's body and those below it
        self._main_bodies = np.array(sub, np.int64)
        self._main_geoms = np.nonzero(np.isin(m.geom_bodyid, self._main_bodies))[0]
        self.layout = self._probe(body, free, space)
        self.env.np_random = np.random.default_rng(seed)
        self.rewards = rewards
        if not rewards and task in SUCCESS_ONLY and getattr(self.env, "reward_function_version", "v2") == "v2":
            crit, env = SUCCESS_ONLY[task], self.env
            env.evaluate_state = lambda obs, action: (0.0, {"success": crit(obs, env)})

    @staticmethod
    def _below(m, b: int, root: int) -> bool:
        while b > 0 and b != root:
            b = int(m.body_parentid[b])
        return b == root

    # ---- layout ---------------------------------------------------------------------------
    def _model_arrays(self) -> dict:
        m = self.env.model
        return {n: np.array(getattr(m, n), copy=True) for n in dir(m)
                if not n.startswith("_") and isinstance(getattr(m, n, None), np.ndarray)
                and getattr(m, n).dtype.kind in "biuf"}

    def _probe(self, body: int, free: bool, space) -> SimLayout:
        """Runs every setting's reset for a few seeds (and a few steps) to find the model fields and
        Python attributes an episode touches; the layout lists them in a fixed order."""
        mj = self._mj
        m = self.env.model
        before = self._model_arrays()
        changed = set(_BASE_MODEL_FIELDS)
        for setting in SETTINGS:
            if setting == "mid_episode_reposition" and not free:
                continue
            for seed in (1, 2):
                self._reset_env(seed, setting)
                for _ in range(2):
                    self.env.step(np.array([0.1, -0.1, 0.1, 0.5], np.float32))
                after = self._model_arrays()
                changed |= {n for n, a in after.items() if not np.array_equal(a, before[n])}
        # fields MuJoCo itself writes while simulating are caches of the collision code (e.g.
        # mesh_polynormal), not episode parameters: left out (exactness holds without them: tests)
        self._reset_env(1, "training")
        snap = self._model_arrays()
        for _ in range(3):
            self.env.step(np.array([0.1, -0.1, -0.1, 0.5], np.float32))
        changed -= {n for n, a in self._model_arrays().items() if not np.array_equal(a, snap[n])}
        self._restore_model_pristine()
        fields, start = [], 0
        for name in sorted(changed):
            a = getattr(m, name)
            fields.append(Field(name, tuple(a.shape), a.dtype.name, start, start + a.size))
            start += a.size
        for name in _STAT_FIELDS:
            a = np.asarray(getattr(m.stat, name))
            fields.append(Field("stat." + name, tuple(a.shape), "float64", start, start + max(a.size, 1)))
            start += max(a.size, 1)
        mj_size = int(mj.mj_stateSize(m, self.spec))
        attrs, pos = [], mj_size + start
        aliases = []
        for name, v in sorted(self.env.__dict__.items()):
            if name in _SKIP_ATTRS or not _is_num(v):
                continue
            alias = self._alias_of(v)
            if alias is not None:
                aliases.append((name,) + alias)
                continue
            shape, dtype = _kind(v)
            size = int(np.prod(shape, dtype=np.int64)) if shape else 1
            attrs.append(Field(name, shape, dtype, pos, pos + size + 1))  # last slot: 1.0 = the attribute is None
            pos += size + 1
        qadr = int(m.jnt_qposadr[self._obj_joint]) if free else -1
        vadr = int(m.jnt_dofadr[self._obj_joint]) if free else -1
        lo, hi = np.asarray(space.low), np.asarray(space.high)
        return SimLayout(self.task, mj_size, tuple(fields), tuple(attrs), tuple(aliases), pos, body, qadr, vadr,
                         (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))

    def _alias_of(self, v):
        """(MjData field, flat start, shape) if ``v`` is a view into an MjData array, else None."""
        if not isinstance(v, np.ndarray) or v.base is None:
            return None
        d = self.env.data
        lo, hi = np.lib.array_utils.byte_bounds(v)
        for n in dir(d):
            if n.startswith("_"):
                continue
            a = getattr(d, n, None)
            if isinstance(a, np.ndarray) and a.size and a.dtype == v.dtype:
                alo, ahi = np.lib.array_utils.byte_bounds(a)
                if alo <= lo and hi <= ahi:
                    start = (lo - alo) // a.itemsize
                    if not v.flags.c_contiguous:
                        raise RuntimeError(f"Meta-World attribute aliases a strided view of data.{n}")
                    return n, int(start), tuple(v.shape)
        return None

    def _bind_aliases(self) -> None:
        d, env = self.env.data, self.env
        for name, field, start, shape in self.layout.aliases:
            flat = getattr(d, field).reshape(-1)
            env.__dict__[name] = flat[start:start + int(np.prod(shape, dtype=np.int64))].reshape(shape)

    # ---- read / restore ---------------------------------------------------------------------
    def read(self) -> np.ndarray:
        """float64[D]: the current state (see the module doc)."""
        mj, m, env, L = self._mj, self.env.model, self.env, self.layout
        out = np.empty(L.size, np.float64)
        mj.mj_getState(m, env.data, out[:L.mj_size], self.spec)
        off = L.mj_size
        for f in L.model_fields:
            src = getattr(m.stat, f.name[5:]) if f.name.startswith("stat.") else getattr(m, f.name)
            out[off + f.start:off + f.stop] = np.asarray(src, np.float64).reshape(-1)
        for f in L.py_attrs:
            v = env.__dict__.get(f.name)
            if v is None:
                out[f.start:f.stop - 1] = 0.0
                out[f.stop - 1] = 1.0
                continue
            if np.shape(v) != f.shape:
                raise RuntimeError(f"Meta-World attribute {f.name!r} changed shape ({np.shape(v)} vs {f.shape}); "
                                   "cannot record the state exactly")
            out[f.start:f.stop - 1] = np.asarray(v, np.float64).reshape(-1)
            out[f.stop - 1] = 0.0
        return out

    def restore(self, sim: np.ndarray) -> None:
        """Set the env to ``sim`` float64[D] (exactly: every part the next step reads)."""
        mj, m, env, L = self._mj, self.env.model, self.env, self.layout
        sim = np.asarray(sim, np.float64)
        if sim.shape != (L.size,):
            raise ValueError(f"state: expected sim of shape ({L.size},) for {L.task}, got {sim.shape}")
        off = L.mj_size
        for f in L.model_fields:
            vals = sim[off + f.start:off + f.stop]
            if f.name.startswith("stat."):
                name = f.name[5:]
                if f.shape:
                    getattr(m.stat, name)[:] = vals
                else:
                    setattr(m.stat, name, float(vals[0]))
            else:
                getattr(m, f.name)[...] = vals.reshape(f.shape).astype(f.dtype)
        kept = None if self.warm_start else env.data.qacc_warmstart.copy()
        mj.mj_setState(m, env.data, np.array(sim[:L.mj_size], np.float64, copy=True), self.spec)  # (JAX buffers are read-only)
        if kept is not None:  # the planted bug: the warm start is whatever this env computed last
            env.data.qacc_warmstart[:] = kept
        if self.restore_py:
            for f in L.py_attrs:
                vals = sim[f.start:f.stop - 1]
                if sim[f.stop - 1] != 0.0:
                    v = None
                elif f.dtype == "bool":
                    v = bool(vals[0])
                elif f.dtype == "int":
                    v = int(vals[0])
                elif f.dtype == "float":
                    v = float(vals[0])
                elif not f.shape:
                    v = np.dtype(f.dtype).type(vals[0])
                else:
                    v = vals.reshape(f.shape).astype(f.dtype)
                env.__dict__[f.name] = v
            self._bind_aliases()
        # positions of the restored state (what the observation reads) without touching anything a
        # step reads: mj_forward would also overwrite qacc_warmstart (MuJoCo 3.3), mj_kinematics does not
        mj.mj_kinematics(m, env.data)
        mj.mj_comPos(m, env.data)

    def observe(self) -> np.ndarray:
        """float32[39]: the observation of the current state without advancing the frame stack."""
        env = self.env
        prev = env._prev_obs
        obs = env._get_obs()
        env._prev_obs = prev
        return np.clip(obs, env.sawyer_observation_space.low, env.sawyer_observation_space.high).astype(np.float32)

    # ---- settings -----------------------------------------------------------------------------
    def _restore_model_pristine(self) -> None:
        m = self.env.model
        for name, a in self._pristine.items():
            getattr(m, name)[...] = a
        for name, a in self._pristine_stat.items():
            if a.shape:
                getattr(m.stat, name)[:] = a
            else:
                setattr(m.stat, name, float(a))

    def _ood_rand_vec(self, rng):
        """A reset vector outside the training box: each 3-block with a range is drawn from the box
        widened by OOD_MARGIN of its range on every side, rejected while inside the training box."""
        space = self.env._random_reset_space
        lo, hi = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        w = hi - lo
        out = lo.copy()
        for b in range(0, lo.size, 3):
            blk = slice(b, min(b + 3, lo.size))
            var = w[blk] > 0
            for _ in range(1000):
                x = rng.uniform(lo[blk] - OOD_MARGIN * w[blk], hi[blk] + OOD_MARGIN * w[blk])
                x[~var] = lo[blk][~var]
                inside = np.all((x >= lo[blk]) & (x <= hi[blk]))
                if not inside or not var.any():
                    break
            out[blk] = x
        return out

    def _reset_env(self, seed: int, setting: str) -> np.ndarray:
        """Meta-World's reset for this episode seed and setting; returns the float64[39] obs."""
        if setting not in SETTINGS:
            raise ValueError(f"setting: unknown setting {setting!r}; known: {SETTINGS}")
        env, m = self.env, self.env.model
        self._restore_model_pristine()
        rng = np.random.default_rng([int(seed) % 2**32, SETTINGS.index(setting)])
        env.np_random = np.random.default_rng(int(seed) % 2**32)
        env.__dict__.pop("_get_state_rand_vec", None)
        env.hand_init_pos = np.array(env.init_config["hand_init_pos"], np.float64)
        if setting == "unseen_position":
            env._get_state_rand_vec = lambda: self._set_last(self._ood_rand_vec(rng))
        elif setting == "unseen_robot_init":
            d = rng.uniform([-ROBOT_INIT_XY, -ROBOT_INIT_XY, -ROBOT_INIT_Z], [ROBOT_INIT_XY, ROBOT_INIT_XY, ROBOT_INIT_Z])
            env.hand_init_pos = np.clip(env.hand_init_pos + d, env.mocap_low, env.mocap_high)
        elif setting == "heavy_object":
            b = self._main_bodies
            m.body_mass[b] = self._pristine["body_mass"][b] * HEAVY_FACTOR
            m.body_inertia[b] = self._pristine["body_inertia"][b] * HEAVY_FACTOR
            self._mj.mj_setConst(m, env.data)
        elif setting == "slippery_object":
            g = self._main_geoms
            m.geom_friction[g, 0] = SLIPPERY_FRICTION
            m.geom_priority[g] = int(m.geom_priority.max()) + 1
        obs, _ = env.reset()
        env.__dict__.pop("_get_state_rand_vec", None)
        env._last_stable_obs = np.array(obs, np.float64)  # else the previous episode's (read only after a sim exception)
        return obs

    def _set_last(self, v):
        self.env._last_rand_vec = v
        return v

    def reposition(self, u: np.ndarray, min_dist: float) -> None:
        """Move the free object to a new xy of its training range at least ``min_dist`` from where it
        is (the first of the candidates ``u`` float[T, 2] in [0, 1)^2 that is; else the farthest), at
        rest, orientation kept."""
        L, d = self.layout, self.env.data
        lo, hi = np.asarray(L.object_low), np.asarray(L.object_high)
        cand = lo + np.asarray(u, np.float64).reshape(-1, 2) * (hi - lo)
        old = d.qpos[L.free_qpos:L.free_qpos + 2].copy()
        dist = np.linalg.norm(cand - old, axis=1)
        ok = np.nonzero(dist >= min_dist)[0]
        xy = cand[ok[0]] if ok.size else cand[int(np.argmax(dist))]
        d.qpos[L.free_qpos:L.free_qpos + 2] = xy
        d.qvel[L.free_qvel:L.free_qvel + 6] = 0.0

    # ---- executor ops --------------------------------------------------------------------------
    def reset_one(self, seed: int, setting: str) -> dict:
        obs = self._reset_env(seed, setting)
        script = np.array([-1.0, REPOSITION_MIN_DIST], np.float32)
        if setting == "mid_episode_reposition":
            if not self.layout.has_free_object:
                raise ValueError(f"setting: 'mid_episode_reposition' moves a free object; task {self.task!r} has none")
            script[0] = REPOSITION_STEP
        return dict(sim=self.read()[None], script=script[None], obs=obs.astype(np.float32)[None])

    def reset(self, seed: int, setting: str = "training") -> dict:
        return self.reset_one(seed, setting)

    def reset_many(self, seeds, setting: str = "training") -> dict:
        outs = [self.reset_one(int(s), setting) for s in seeds]
        return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

    def refresh(self, batch: dict) -> dict:
        outs = []
        for i in range(batch["sim"].shape[0]):
            self.restore(batch["sim"][i])
            outs.append(dict(sim=self.read()[None], script=np.asarray(batch["script"][i:i + 1], np.float32),
                             obs=self.observe()[None]))
        return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        """Step each particle: batch {"sim" float64[n, D], "script" float32[n, 2]}, actions float32[n, K, 4],
        edit {"u": float32[n, T, 2]} (the reposition candidates of each particle's chunk) or None.
        Returns sim, script, obs float32[n, 39], success bool[n, K], reward float32[n, K]."""
        actions = np.asarray(actions, np.float32)
        n, k = actions.shape[:2]
        if actions.ndim != 3 or actions.shape[2] != ACT_DIM:
            raise ValueError(f"actions: expected shape (n, K, {ACT_DIM}), got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions: non-finite values (NaN or inf)")
        env = self.env
        sims = np.empty((n, self.layout.size), np.float64)
        obs = np.empty((n, OBS_DIM), np.float32)
        success = np.zeros((n, k), bool)
        reward = np.zeros((n, k), np.float32)
        script = np.asarray(batch["script"], np.float32)
        for i in range(n):
            self.restore(batch["sim"][i])
            at = int(round(float(script[i, 0])))
            o = None
            for j in range(k):
                if at >= 0 and env.curr_path_length == at and self.layout.has_free_object:
                    self.reposition(edit["u"][i] if edit is not None else np.full((1, 2), 0.5), float(script[i, 1]))
                o, r, _, _, info = env.step(actions[i, j])
                success[i, j] = bool(info["success"])
                reward[i, j] = r
            sims[i] = self.read()
            obs[i] = o.astype(np.float32) if o is not None else self.observe()
        return dict(sim=sims, script=script.copy(), obs=obs, success=success, reward=reward)

    def close(self) -> None:
        self.env.close()


@dataclasses.dataclass(frozen=True)
class MetaWorldSims:
    """Factory of Meta-World simulators for :mod:`worldmodels.executors` (picklable)."""

    task: str
    warm_start: bool = True
    restore_py: bool = True
    rewards: bool = True
    name: str = "Meta-World"

    def setup_worker(self) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")

    def build(self, seed: int) -> MetaWorldSim:
        return MetaWorldSim(self.task, seed=seed, warm_start=self.warm_start, restore_py=self.restore_py,
                            rewards=self.rewards)


@functools.lru_cache(maxsize=None)
def task_names() -> tuple:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return tuple(sorted(ALL_V3_ENVIRONMENTS))


# ---- scripted experts (metaworld.policies), run next to the simulator ------------------------------

def expert_for(task: str):
    """Meta-World's scripted expert policy of ``task`` (``metaworld.policies.ENV_POLICY_MAP``)."""
    from metaworld.policies import ENV_POLICY_MAP

    if task not in ENV_POLICY_MAP:
        raise ValueError(f"task: no scripted expert for {task!r}")
    return ENV_POLICY_MAP[task]()


def expert_action(policy, obs) -> np.ndarray:
    """float32[4]: the expert's action for obs (clipped to the action space, as the env clips)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "Constant(s) may be too high": the env clips
        return np.clip(policy.get_action(np.asarray(obs, np.float64)), -1.0, 1.0).astype(np.float32)


def _expert_plan(self, batch: dict, k: int, noise: float = 0.0, seed: int = 0, advance: bool | None = None) -> dict:
    """The scripted expert's next ``k`` clean actions from each state (``plan`` float32[n, k, 4]), and,
    with ``advance`` (default: ``noise > 0``), the state after executing the plan's first action plus
    N(0, noise^2) noise (``sim``/``script``/``obs`` of the next state, ``success`` bool[n]): one DART
    step of a demonstration. ``seed`` seeds the noise of row i as (seed, i)."""
    advance = noise > 0 if advance is None else advance
    if not hasattr(self, "_expert"):
        self._expert = expert_for(self.task)
    n = batch["sim"].shape[0]
    plan = np.zeros((n, k, ACT_DIM), np.float32)
    out = dict(sim=np.asarray(batch["sim"], np.float64).copy(), script=np.asarray(batch["script"], np.float32),
               obs=np.asarray(batch["obs"], np.float32).copy(), success=np.zeros(n, bool))
    for i in range(n):
        self.restore(batch["sim"][i])
        o = np.array(self.env._last_stable_obs, np.float64)  # the exact float64 observation of this state
        for j in range(k):
            plan[i, j] = expert_action(self._expert, o)
            o, _, _, _, _ = self.env.step(plan[i, j])
        if advance:
            rng = np.random.default_rng([int(seed) % 2**32, i])
            a = np.clip(plan[i, 0] + rng.normal(0.0, noise, ACT_DIM), -1.0, 1.0).astype(np.float32)
            self.restore(batch["sim"][i])
            o, _, _, _, info = self.env.step(a)
            out["sim"][i], out["obs"][i], out["success"][i] = self.read(), o.astype(np.float32), bool(info["success"])
    out["plan"] = plan
    return out


MetaWorldSim.expert_plan = _expert_plan
MetaWorldSim.extra_ops = ("expert_plan",)
