"""PickCube-v1 benchmark settings: the training setting, the execution axis of paper.md E.1, and a
dynamics axis (physical shifts that need no rendering).

``SettingWorld`` wraps a :class:`worldmodels.maniskill.ManiSkillWorld` built with the task hook of
:mod:`worldmodels.maniskill.task_state` (:func:`make_base_world`) and puts the shift in the world
(the policy never sees which setting it is in). Everything is jittable: resets and the mid-episode
event go through the bridge's ``pure_callback``.

Settings (cube half size 0.02 m; ManiSkill's PickCube frame: table centre at the origin):

* ``training``: ManiSkill's own PickCube randomisation: cube xy ~ U[-0.1, 0.1]^2 with a random yaw,
  goal xy ~ U[-0.1, 0.1]^2, goal z ~ 0.02 + U[0, 0.3], robot joints at rest + N(0, 0.02^2).
* ``unseen_position``: cube AND goal xy drawn outside the training square, from the ring
  0.1 < max(|x|, |y|) <= 0.16 (goal z as in training).
* ``unseen_robot_init``: the 7 arm joints additionally perturbed by U[-0.3, 0.3] rad at reset.
* ``mid_episode_reposition``: training resets; just before low-level step 5 the cube is moved to a
  new position of the training square, at least 0.06 m from where it was, with a new yaw and zero
  velocity.
* ``heavy_cube`` (dynamics): a steel cube of the same size: 7850 kg/m^3 x (0.04 m)^3 = 0.502 kg
  instead of ManiSkill's 0.064 kg (1000 kg/m^3); the arm's controller carries a load 8x heavier.
* ``slippery_cube`` (dynamics): the cube's friction coefficient 0.05 (a PTFE-like surface) instead
  of ManiSkill's 0.3: against the table it slides 6x more easily; against the Panda fingers
  (friction 2.0, PhysX averages the two) the grip friction drops from 1.15 to 1.025.

The episode's script lives in the particle state (``ManiSkillState.task``, see
:mod:`worldmodels.maniskill.task_state`): the reset writes the reposition step (or -1) and the cube's
mass and friction there, so a state copied from the real episode carries the same event and the
same physics. The reposition event fires inside ``step`` for imagined and executed rollouts alike;
its random target (position and yaw) is drawn from the chunk's ``key`` when it fires. Under
``worldmodels.clone.ClonableWorld`` (the bench's ``clone`` world model) that key comes from the random
stream carried in the state, so the planner imagines exactly the environment's move; under
``ResampledWorld`` (``resampled``) it comes from the planner's key, so imagination redraws the target.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from psmc.keys import check_key
from worldmodels.maniskill import task_state
from worldmodels.maniskill.world import ManiSkillState, ManiSkillWorld, make_world

SETTINGS = ("training", "unseen_position", "unseen_robot_init", "mid_episode_reposition", "heavy_cube",
            "slippery_cube")
AXES = {"training": ["training"],
        "execution": ["unseen_position", "unseen_robot_init", "mid_episode_reposition"],
        "dynamics": ["heavy_cube", "slippery_cube"]}
EPISODE_STEPS = 80
CHUNK_LEN = 8

TRAIN_HALF = 0.1          # training square half-size (ManiSkill's cube_spawn_half_size)
OOD_HALF = 0.16           # outer half-size of the unseen-position ring
CUBE_HALF = 0.02
ROBOT_INIT_NOISE = 0.3    # rad, uniform, on the 7 arm joints (training: N(0, 0.02^2))
REPOSITION_STEP = 5
REPOSITION_MIN_DIST = 0.06
HEAVY_CUBE_MASS = 7850.0 * 0.04 ** 3   # kg: steel; ManiSkill's cube is 1000 kg/m^3 (0.064 kg)
SLIPPERY_FRICTION = 0.05               # PTFE-like; ManiSkill's default material: 0.3


def make_base_world(env_id: str = "PickCube-v1", control_mode: str = "pd_ee_delta_pos", **kwargs) -> ManiSkillWorld:
    """``worldmodels.maniskill.make_world`` with the task hook the settings need (task float32[3])."""
    return make_world(env_id, control_mode, task_hook=task_state.HOOK_NAME, **kwargs)


def _yaw_quat(yaw):
    """wxyz quaternion of a rotation by ``yaw`` about z."""
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])


def _ring_xy(key, tries: int = 16):
    """xy uniform on the ring TRAIN_HALF < max(|x|, |y|) <= OOD_HALF (rejection, ``tries`` candidates;
    the chance that all fail is (0.2/0.32)^(2*16) < 1e-6, then the last is pushed onto the ring)."""
    cand = jax.random.uniform(key, (tries, 2), minval=-OOD_HALF, maxval=OOD_HALF)
    ok = jnp.max(jnp.abs(cand), axis=1) > TRAIN_HALF
    first = jnp.argmax(ok)
    xy = cand[first]
    pushed = xy / jnp.maximum(jnp.max(jnp.abs(xy)), 1e-6) * (TRAIN_HALF + 1e-3)
    return jnp.where(ok[first], xy, pushed)


def _away_xy(key, old_xy, tries: int = 16):
    """xy uniform on the training square at least REPOSITION_MIN_DIST from ``old_xy`` (rejection)."""
    cand = jax.random.uniform(key, (tries, 2), minval=-TRAIN_HALF, maxval=TRAIN_HALF)
    ok = jnp.linalg.norm(cand - old_xy, axis=1) >= REPOSITION_MIN_DIST
    first = jnp.argmax(ok)
    return jnp.where(ok[first], cand[first], -jnp.sign(old_xy) * TRAIN_HALF * 0.8)


def cube_record(xy, yaw):
    """float32[13] actor state of the cube resting at ``xy`` with ``yaw``, at rest."""
    return jnp.concatenate([xy, jnp.array([CUBE_HALF]), _yaw_quat(yaw), jnp.zeros(6)]).astype(jnp.float32)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["base"],
                   meta_fields=["setting", "episode_steps"])
@dataclasses.dataclass(frozen=True)
class SettingWorld:
    """A WorldModel (and the bench's real environment) for one PickCube setting."""

    base: ManiSkillWorld
    setting: str
    episode_steps: int = EPISODE_STEPS

    def __post_init__(self):
        if self.setting not in SETTINGS:
            raise ValueError(f"setting must be one of {SETTINGS}, got {self.setting!r}")
        if self.base.layout.task_dim != len(task_state.FIELDS):
            raise ValueError(f"base: the settings keep the episode's script in the task state "
                             f"(float32[{len(task_state.FIELDS)}]); build the world with make_base_world() "
                             f"(task_hook={task_state.HOOK_NAME!r}), got task_dim {self.base.layout.task_dim}")

    @property
    def chunk_len(self) -> int:
        return self.base.chunk_len

    @property
    def layout(self):
        return self.base.layout

    def observe(self, state: ManiSkillState):
        return self.base.observe(state)

    def reset(self, key) -> ManiSkillState:
        """Episode start for this setting (ManiSkill's randomisation, then the setting's shift and
        its script in ``task``)."""
        check_key(key)
        k_base, k_shift = jax.random.split(key)
        state = self.base.reset(k_base)
        task = jnp.asarray(task_state.DEFAULTS)
        if self.setting == "mid_episode_reposition":
            task = task.at[0].set(REPOSITION_STEP)
        elif self.setting == "heavy_cube":
            task = task.at[1].set(HEAVY_CUBE_MASS)
        elif self.setting == "slippery_cube":
            task = task.at[2].set(SLIPPERY_FRICTION)
        state = state._replace(task=jnp.broadcast_to(task, state.task.shape).astype(jnp.float32))
        if self.setting not in ("unseen_position", "unseen_robot_init"):
            return state
        L = self.layout
        phys = state.physics
        if self.setting == "unseen_position":
            k1, k2, k3 = jax.random.split(k_shift, 3)
            cube = L.slice_of("cube")
            goal = L.slice_of("goal_site")
            yaw = jax.random.uniform(k3, (), minval=-jnp.pi, maxval=jnp.pi)
            phys = phys.at[cube].set(cube_record(_ring_xy(k1), yaw))
            phys = phys.at[goal.start:goal.start + 2].set(_ring_xy(k2))
        else:
            robot = L.slice_of(self._robot_name())
            q0 = robot.start + 13  # after root pose (7) and root velocities (6)
            noise = jax.random.uniform(k_shift, (7,), minval=-ROBOT_INIT_NOISE, maxval=ROBOT_INIT_NOISE)
            phys = phys.at[q0:q0 + 7].add(noise)
        return self.base.refresh(state._replace(physics=phys))

    def _robot_name(self) -> str:
        return self.layout.articulation_dofs[0][0]

    def step(self, state: ManiSkillState, actions, key):
        """One chunk. The scheduled reposition (``state.task[0]``, the elapsed step it happens at;
        -1 = none) fires inside it when due; its target is drawn from ``key``."""
        k_noise, k_xy, k_yaw = jax.random.split(key, 3)
        cube = self.layout.slice_of("cube")
        old_xy = state.physics[cube.start:cube.start + 2]
        new = cube_record(_away_xy(k_xy, old_xy), jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi))
        at = jnp.round(state.task[0]).astype(jnp.int32)
        return self.base.step_with_edit(state, actions, k_noise, "cube", at, new)
