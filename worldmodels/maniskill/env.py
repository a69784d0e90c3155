"""Host side of the ManiSkill bridge: one ManiSkill3 env, restored from and read into flat arrays.

Everything a restore needs is a handful of flat numpy arrays per particle (a "boundary record"):

    physics:    float32[D_phys]   ``scene.get_sim_state()`` flattened: actor poses/velocities, articulation root, qpos, qvel
    controller: float32[D_ctrl]   flattened ``agent.get_controller_state()`` (non-empty for *_target_* modes;
                                  ``set_state_dict`` ignores it, so it is restored separately)
    elapsed:    int32[]           ``env._elapsed_steps`` (``set_state_dict`` does not restore it either)
    task:       float32[D_task]   task state that lives outside physics, through a registered TaskHook
    obs:        float32[D_obs]    the state observation at this boundary (a cache; not needed to restore)

A batch is the same with a leading particle axis. :class:`SimEnv` works for ``num_envs`` rows at once
(1 on physx_cpu, N on physx_cuda). This module imports torch and mani_skill; the JAX side does not.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import numpy as np

from worldmodels.executors import slice_edit
from worldmodels.maniskill.headless import physics_only_render_stub

BOUNDARY_FIELDS = ("physics", "controller", "elapsed", "task", "obs")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Static description of the simulated task (hashable; shared by every worker).

    ``env_kwargs`` is a tuple of (name, value) pairs passed to ``gym.make`` (e.g.
    ``(("robot_init_qpos_noise", 0.02),)``).
    """

    env_id: str = "PickCube-v1"
    control_mode: str = "pd_ee_delta_pos"
    obs_mode: str = "state"
    reward_mode: str = "sparse"
    sim_backend: str = "physx_cpu"
    render_backend: str = "none"
    task_hook: str | None = None
    env_kwargs: tuple = ()

    def __post_init__(self):
        if self.sim_backend not in ("physx_cpu", "physx_cuda"):
            raise ValueError(f"sim_backend must be 'physx_cpu' or 'physx_cuda', got {self.sim_backend!r}")
        if self.obs_mode != "state":
            raise ValueError(f"obs_mode must be 'state' (the bridge returns flat state observations), "
                             f"got {self.obs_mode!r}")
        if self.task_hook is not None and self.task_hook not in TASK_HOOKS:
            raise ValueError(f"task_hook {self.task_hook!r} is not registered; known: {sorted(TASK_HOOKS)}")


class TaskHook(NamedTuple):
    """Task state outside physics: ``get(env) -> float32[n, size]``, ``set(env, float32[n, size])``,
    and optionally ``reset(env)``, called after every ``env.reset`` (the task's defaults).

    Used for state a task keeps in Python attributes rather than in actors (physics); e.g. a goal
    that is not a (kinematic) actor, an episode's scheduled event, or physical parameters set at run
    time (``worldmodels.maniskill.task_state``). PickCube/PushCube keep their goal in a kinematic
    actor, which ``get_state`` already covers, so they need no hook for it.
    """

    size: int
    get: Callable
    set: Callable
    reset: Callable | None = None


TASK_HOOKS: dict[str, TaskHook] = {}


def register_task_hook(name: str, hook: TaskHook) -> None:
    """Register a :class:`TaskHook` under ``name`` (worker processes must import the registering module)."""
    TASK_HOOKS[name] = hook


class StateLayout(NamedTuple):
    """Sizes of one particle's boundary record, probed from a live env."""

    physics_dim: int
    controller_fields: tuple  # ((uid, name, size), ...) in flattening order
    task_dim: int
    obs_dim: int
    act_dim: int
    actor_slices: tuple  # ((name, start, stop), ...) of each actor / articulation in ``physics``
    articulation_dofs: tuple  # ((name, dof), ...)

    @property
    def controller_dim(self) -> int:
        return int(sum(f[2] for f in self.controller_fields))

    def slice_of(self, name: str) -> slice:
        for n, a, b in self.actor_slices:
            if n == name:
                return slice(a, b)
        raise KeyError(f"no actor/articulation {name!r}; have {[n for n, _, _ in self.actor_slices]}")


def _to_np(t) -> np.ndarray:
    """torch -> numpy; CUDA tensors go through a host copy and DLPack (no extra copy on the host)."""
    t = t.detach()
    if t.device.type != "cpu":
        t = t.to("cpu")
    return np.from_dlpack(t.contiguous())


class SimEnv:
    """One ManiSkill env with ``num_envs`` rows, restored from / read into flat numpy arrays."""

    def __init__(self, spec: EnvSpec, num_envs: int = 1, seed: int = 0):
        import gymnasium as gym
        import mani_skill.envs  # noqa: F401  (registers the tasks)
        import torch

        if spec.sim_backend == "physx_cpu" and num_envs != 1:
            raise ValueError(f"num_envs must be 1 on physx_cpu (ManiSkill's CPU backend), got {num_envs}")
        self.spec = spec
        self.num_envs = num_envs
        self._torch = torch
        with physics_only_render_stub(spec.obs_mode, spec.render_backend):
            env = gym.make(spec.env_id, num_envs=num_envs, obs_mode=spec.obs_mode,
                           reward_mode=spec.reward_mode, control_mode=spec.control_mode,
                           sim_backend=spec.sim_backend, render_backend=spec.render_backend,
                           render_mode=None, **dict(spec.env_kwargs))
            self.env = env.unwrapped
            obs, _ = self.env.reset(seed=seed)
        self.device = self.env.device
        self._canonical = None  # physics of reset(seed=0): the state whose contacts reset/refresh read
        if spec.task_hook is not None and spec.task_hook not in TASK_HOOKS:  # e.g. a worker that did not import it
            raise ValueError(f"task_hook {spec.task_hook!r} is not registered in this process; import the module "
                             f"that registers it first (known: {sorted(TASK_HOOKS)})")
        self.hook = TASK_HOOKS[spec.task_hook] if spec.task_hook else None
        self.layout = self._probe_layout(obs)

    # ---- layout -------------------------------------------------------------------------
    def _probe_layout(self, obs) -> StateLayout:
        sd = self.env.scene.get_sim_state()
        slices, dofs, start = [], [], 0
        for group in ("actors", "articulations"):
            for name, t in sd[group].items():
                slices.append((name, start, start + int(t.shape[-1])))
                start += int(t.shape[-1])
        for name, art in self.env.scene.articulations.items():
            dofs.append((name, int(art.max_dof)))
        ctrl = self.env.agent.get_controller_state()
        fields = tuple((uid, name, int(v.shape[-1])) for uid in sorted(ctrl)
                       for name, v in sorted(ctrl[uid].items()))
        phys_dim = int(self._physics().shape[-1])
        order = list(self.env._init_raw_state["actors"]) + list(self.env._init_raw_state["articulations"])
        if phys_dim != start or order != [n for n, _, _ in slices]:
            raise RuntimeError("ManiSkill's set_state order differs from get_sim_state's; cannot restore")
        act_dim = int(np.prod(self.env.single_action_space.shape))
        return StateLayout(phys_dim, fields, self.hook.size if self.hook else 0,
                           int(obs.shape[-1]), act_dim, tuple(slices), tuple(dofs))

    # ---- restore / read -----------------------------------------------------------------
    def _physics(self):
        """torch float[n, D_phys]: actors then articulations, the order ``env.set_state`` reads.

        (``env.get_state()`` also appends the controller state in *_target_* modes, which
        ``env.set_state`` ignores; the bridge keeps it in its own leaf instead.)
        """
        sim = self.env.scene.get_sim_state()
        parts = list(sim["actors"].values()) + list(sim["articulations"].values())
        return self._torch.cat(parts, dim=-1)

    def _tensor(self, x, dtype=None):
        t = self._torch.from_dlpack(np.ascontiguousarray(x))
        return t.to(device=self.device, dtype=dtype) if dtype is not None else t.to(self.device)

    def restore(self, physics, controller, elapsed, task) -> None:
        """Set all ``num_envs`` rows: physics float32[n, Dp], controller float32[n, Dc], elapsed int32[n]."""
        torch = self._torch
        self.env.set_state(self._tensor(physics, torch.float32))
        if self.layout.controller_fields:
            ctrl, col = {}, 0
            c = self._tensor(controller, torch.float32)
            for uid, name, size in self.layout.controller_fields:
                ctrl.setdefault(uid, {})[name] = c[:, col:col + size].clone()
                col += size
            self.env.agent.set_controller_state(ctrl)
        self.env._elapsed_steps[:] = self._tensor(np.asarray(elapsed, np.int32), torch.int32)
        if self.hook is not None:
            self.hook.set(self.env, np.asarray(task, np.float32))

    def read(self) -> dict:
        """The current boundary record of all rows (without obs)."""
        ctrl = self.env.agent.get_controller_state()
        parts = [_to_np(ctrl[uid][name]).reshape(self.num_envs, -1)
                 for uid, name, _ in self.layout.controller_fields]
        controller = (np.concatenate(parts, axis=-1).astype(np.float32) if parts
                      else np.zeros((self.num_envs, 0), np.float32))
        task = (np.asarray(self.hook.get(self.env), np.float32).reshape(self.num_envs, -1)
                if self.hook else np.zeros((self.num_envs, 0), np.float32))
        return dict(physics=_to_np(self._physics()).astype(np.float32),
                    controller=controller,
                    elapsed=_to_np(self.env._elapsed_steps).astype(np.int32).reshape(self.num_envs),
                    task=task)

    def observe(self) -> np.ndarray:
        """float32[n, D_obs] state observation of the current (restored) state."""
        return _to_np(self.env.get_obs()).astype(np.float32).reshape(self.num_envs, -1)

    def settle_contacts(self) -> None:
        """Make this env's contact buffers those of one physics step from a canonical state.

        Contact-derived observation entries (PickCube's ``is_grasped``) are read from the contacts of
        the last physics step. After a reset or a restore without a step they would be the contacts
        of whatever this env simulated last (the previous episode, another particle, another
        worker's history), so a reset's or refresh's observation would depend on that history
        (e.g. ``is_grasped = 1`` at the start of an episode that followed a successful one). Called
        before such reads, it simulates one physics step from the physics of ``reset(seed=0)``
        (robot at rest, gripper open, nothing grasped), the same in every process; the caller then
        resets or restores the state it wants, so only the contact buffers are affected.
        """
        if self._canonical is None:
            with physics_only_render_stub(self.spec.obs_mode, self.spec.render_backend):
                self.env.reset(seed=0)
            self._canonical = self._physics().clone()
        self.env.set_state(self._canonical)
        self.env.scene.step()

    # ---- chunk ---------------------------------------------------------------------------
    def edit_physics(self, start: int, stop: int, values: np.ndarray, rows: np.ndarray) -> None:
        """Overwrite ``physics[rows, start:stop]`` of the live env with ``values`` float32[len(rows), stop-start]."""
        phys = self._physics().clone()
        idx = self._torch.as_tensor(np.asarray(rows), device=phys.device, dtype=self._torch.long)
        phys[idx, start:stop] = self._tensor(values, self._torch.float32)
        self.env.set_state(phys)

    def step_chunk(self, actions: np.ndarray, edit: dict | None = None) -> dict:
        """Execute float32[n, K, A] low-level actions from the current state.

        ``edit`` (optional): an event inside the chunk, ``{"at": int32[n], "start": int, "stop": int,
        "values": float32[n, stop-start]}``: just before the low-level step whose elapsed count is
        ``at[i]``, row i's ``physics[start:stop]`` is overwritten (e.g. the cube is moved at step 5).
        Returns the next boundary record plus success/reward bool/float32[n, K].
        """
        n, k = actions.shape[0], actions.shape[1]
        success = np.zeros((n, k), bool)
        reward = np.zeros((n, k), np.float32)
        obs = None
        start_elapsed = _to_np(self.env._elapsed_steps).astype(np.int64).reshape(n)
        for i in range(k):
            if edit is not None:
                rows = np.nonzero(np.asarray(edit["at"]).reshape(n) == start_elapsed + i)[0]
                if rows.size:
                    self.edit_physics(edit["start"], edit["stop"], np.asarray(edit["values"])[rows], rows)
            obs, rew, _, _, info = self.env.step(self._tensor(actions[:, i], self._torch.float32))
            success[:, i] = _to_np(info["success"]).reshape(n)
            reward[:, i] = _to_np(self._torch.as_tensor(rew)).reshape(n)
        rec = self.read()
        rec["obs"] = (_to_np(obs).astype(np.float32).reshape(n, -1) if obs is not None else self.observe())
        rec["success"], rec["reward"] = success, reward
        return rec

    def reset(self, seed: int) -> dict:
        """ManiSkill's own episode randomisation for ``seed``; returns the boundary record."""
        self.settle_contacts()
        with physics_only_render_stub(self.spec.obs_mode, self.spec.render_backend):
            obs, _ = self.env.reset(seed=int(seed) if np.isscalar(seed) else [int(x) for x in seed])
        if self.hook is not None and self.hook.reset is not None:
            self.hook.reset(self.env)
        rec = self.read()
        rec["obs"] = _to_np(obs).astype(np.float32).reshape(self.num_envs, -1)
        return rec

    def close(self) -> None:
        self.env.close()


def step_records(sim: SimEnv, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
    """Step each particle of a batch on a num_envs=1 env, one after another (the CPU path).

    batch: boundary record with leading axis n; actions float32[n, K, A]; edit: optional in-chunk
    event (``SimEnv.step_chunk``). Returns the next records.
    """
    n = actions.shape[0]
    outs = []
    for i in range(n):
        sim.restore(batch["physics"][i:i + 1], batch["controller"][i:i + 1],
                    batch["elapsed"][i:i + 1], batch["task"][i:i + 1])
        outs.append(sim.step_chunk(actions[i:i + 1], slice_edit(edit, slice(i, i + 1))))
    return {key: np.concatenate([o[key] for o in outs], axis=0) for key in outs[0]} if outs else {}


def refresh_records(sim: SimEnv, batch: dict) -> dict:
    """Restore each particle and re-read it with its observation (after editing a state by hand).

    Contact-derived observation entries (e.g. PickCube's ``is_grasped``) are not recomputed for the
    edited state (that needs a physics step): they read as for a canonical contact-free state
    (``SimEnv.settle_contacts``), the same in every process, until the next step.
    """
    n = batch["physics"].shape[0]
    outs = []
    for i in range(n):
        sim.settle_contacts()
        sim.restore(batch["physics"][i:i + 1], batch["controller"][i:i + 1],
                    batch["elapsed"][i:i + 1], batch["task"][i:i + 1])
        rec = sim.read()
        rec["obs"] = sim.observe()
        outs.append(rec)
    return {key: np.concatenate([o[key] for o in outs], axis=0) for key in outs[0]}


def reset_records(sim: SimEnv, seeds) -> dict:
    """Boundary records of ``sim.reset(seed)`` for each seed (leading axis len(seeds))."""
    outs = [sim.reset(seed) for seed in seeds]
    return {key: np.concatenate([o[key] for o in outs], axis=0) for key in outs[0]}
