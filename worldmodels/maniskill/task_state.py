"""PickCube task state outside physics, carried in ``ManiSkillState.task`` (TaskHook ``"pickcube_episode"``).

Everything about an episode that is not in ManiSkill's physics state but decides how it unfolds lives
in the particle's ``task`` leaf, float32[3]:

    task[0] = reposition_step   elapsed step just before which the cube is moved (-1: no event);
                                the move itself is made by ``worldmodels.maniskill.settings.SettingWorld.step``
    task[1] = cube_mass         kg (ManiSkill's cube: 0.064 kg, density 1000 kg/m^3, edge 0.04 m)
    task[2] = cube_friction     static = dynamic friction coefficient of the cube's collision shape
                                (ManiSkill's default material: 0.3)

So the episode's script is part of the state: a particle restored to the real state carries the same
scheduled event and the same physical parameters as the environment, for imagined and executed
rollouts alike (paper.md's setting: the world model is the simulator restored to the real state).

Host side (:data:`HOOK`): ``set`` writes the values into the live env at every restore (the mass with
the inertia of a uniform cube of that mass; the friction as a PhysX material on the cube's shapes,
cached per value); ``get`` reads them back; ``reset`` puts ManiSkill's defaults back after
``env.reset``. Physical parameters are only touched when they change, so restores of particles with
the same parameters cost nothing extra. PhysX combines the friction of two touching shapes by their
average: the cube's friction against the Panda fingers (material friction 2.0) changes by half the
cube's change, against the table (0.3) fully.

The CPU backend (num_envs = 1) is what runs here. On the GPU backend (rows of one physx_cuda scene)
``set`` would change each row's cube body, which PhysX GPU does not allow after the scene is built:
settings that change mass or friction are CPU-only (never run on a GPU here).
"""
from __future__ import annotations

import numpy as np

from worldmodels.maniskill.env import TaskHook, register_task_hook

HOOK_NAME = "pickcube_episode"
FIELDS = ("reposition_step", "cube_mass", "cube_friction")
NO_EVENT = -1.0
DEFAULT_MASS = 0.064
DEFAULT_FRICTION = 0.3
DEFAULTS = np.array([NO_EVENT, DEFAULT_MASS, DEFAULT_FRICTION], np.float32)

_ATTR = "_psmc_episode_task"


def _cube_component(env, row: int = 0):
    from sapien.physx import PhysxRigidDynamicComponent

    return env.cube._objs[row].find_component_by_type(PhysxRigidDynamicComponent)


def _material(env, friction: float):
    import sapien

    cache = env.__dict__.setdefault("_psmc_materials", {})
    if friction not in cache:
        cache[friction] = sapien.physx.PhysxMaterial(friction, friction, 0.0)
    return cache[friction]


def _pristine(env, row: int):
    """The cube's mass, inertia and shape materials as ManiSkill built them (read once per row), so
    a default value is restored bit for bit rather than recomputed."""
    store = env.__dict__.setdefault("_psmc_pristine", {})
    if row not in store:
        comp = _cube_component(env, row)
        store[row] = (comp.get_mass(), np.array(comp.get_inertia()),
                      [s.get_physical_material() for s in comp.get_collision_shapes()])
    return store[row]


def _apply(env, row: int, old: np.ndarray, new: np.ndarray) -> None:
    comp = _cube_component(env, row)
    mass, inertia, materials = _pristine(env, row)
    if new[1] != old[1]:
        if not new[1] > 0:
            raise ValueError(f"task: cube_mass must be > 0 kg, got {new[1]}")
        if new[1] == DEFAULTS[1]:
            comp.set_mass(mass)
            comp.set_inertia(inertia)
        else:  # a uniform cube of the new mass: inertia scales with the mass
            comp.set_mass(float(new[1]))
            comp.set_inertia((inertia * (float(new[1]) / mass)).astype(np.float32))
    if new[2] != old[2]:
        if not new[2] >= 0:
            raise ValueError(f"task: cube_friction must be >= 0, got {new[2]}")
        for shape, original in zip(comp.get_collision_shapes(), materials):
            shape.set_physical_material(original if new[2] == DEFAULTS[2] else _material(env, float(new[2])))


def _get(env) -> np.ndarray:
    cur = env.__dict__.get(_ATTR)
    return (np.tile(DEFAULTS, (env.num_envs, 1)) if cur is None else cur).copy()


def _set(env, task) -> None:
    task = np.asarray(task, np.float32).reshape(env.num_envs, len(FIELDS))
    cur = _get(env)
    for row in range(env.num_envs):
        if not np.array_equal(cur[row, 1:], task[row, 1:]):
            _apply(env, row, cur[row], task[row])
    env.__dict__[_ATTR] = task.copy()


def _reset(env) -> None:
    _set(env, np.tile(DEFAULTS, (env.num_envs, 1)))


HOOK = TaskHook(size=len(FIELDS), get=_get, set=_set, reset=_reset)
register_task_hook(HOOK_NAME, HOOK)
