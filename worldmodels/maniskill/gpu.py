"""GPU executor: all N particles in ONE physx_cuda env with num_envs=N (written, not run here).

One chunk for N particles is one batched ``set_state`` (+ controller state, elapsed steps) and K
batched ``env.step`` calls, instead of N * K single-env steps. Host arrays enter torch through DLPack
(``torch.from_dlpack`` on the numpy buffer, then one copy to the GPU); results leave through one copy
to the host and ``np.from_dlpack`` (see ``worldmodels.maniskill.env._to_np``).

A batch smaller than ``num_envs`` is padded by repeating its last particle (the padding rows are
stepped and dropped); a larger one is processed in groups of ``num_envs``.

Status on this machine: NOT RUN. SAPIEN's GPU PhysX downloads its CUDA library at run time and this
machine has no GPU and no network, so the tests of this path are marked ``@pytest.mark.gpu`` and
skipped unless :func:`gpu_physx_available` is True. The numerical behaviour of GPU PhysX (e.g.
whether restores are bit-exact there) is therefore unverified.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from worldmodels.maniskill.env import EnvSpec, SimEnv


def physx_gpu_library_path():
    """Where SAPIEN keeps its PhysX GPU library (``sapien.physx.enable_gpu`` downloads it there)."""
    import sapien.physx

    return Path.home() / ".sapien" / "physx" / sapien.physx.version() / "libPhysXGpu_64.so"


def gpu_physx_available() -> bool:
    """True when torch sees a CUDA device AND the PhysX GPU library is already on disk.

    Never triggers SAPIEN's run-time download (nothing may download at run time).
    """
    try:
        import torch

        return bool(torch.cuda.is_available()) and physx_gpu_library_path().exists()
    except Exception:
        return False


class GpuExecutor:
    """N particles as the N rows of one physx_cuda env (the interface of ``worldmodels.executors.LocalExecutor``)."""

    def __init__(self, spec: EnvSpec, num_envs: int, seed: int = 0):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if spec.sim_backend != "physx_cuda":
            spec = dataclasses.replace(spec, sim_backend="physx_cuda")
        if not gpu_physx_available():
            raise RuntimeError(
                "the GPU backend needs a CUDA device and the PhysX GPU library at "
                f"{physx_gpu_library_path()} (SAPIEN would otherwise download it at run time); "
                "use backend='pool' or 'local' on this machine")
        self.spec = spec
        self.num_envs = int(num_envs)
        self.sim = SimEnv(spec, num_envs=self.num_envs, seed=seed)
        self.layout = self.sim.layout
        self.num_workers = 1

    def _pad(self, batch: dict, lo: int, hi: int) -> dict:
        idx = np.minimum(np.arange(lo, lo + self.num_envs), hi - 1)
        return {k: v[idx] for k, v in batch.items()}

    def _groups(self, n: int):
        for lo in range(0, n, self.num_envs):
            yield lo, min(lo + self.num_envs, n)

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        n, outs = actions.shape[0], []
        for lo, hi in self._groups(n):
            b = self._pad(batch, lo, hi)
            a = self._pad({"a": actions}, lo, hi)["a"]
            e = None if edit is None else dict(edit, **self._pad({"at": edit["at"], "values": edit["values"]}, lo, hi))
            self.sim.restore(b["physics"], b["controller"], b["elapsed"], b["task"])
            out = self.sim.step_chunk(a, e)
            outs.append({k: v[:hi - lo] for k, v in out.items()})
        return {k: np.concatenate([o[k] for o in outs], axis=0) for k in outs[0]}

    def refresh(self, batch: dict) -> dict:
        n, outs = batch["physics"].shape[0], []
        for lo, hi in self._groups(n):
            b = self._pad(batch, lo, hi)
            self.sim.settle_contacts()
            self.sim.restore(b["physics"], b["controller"], b["elapsed"], b["task"])
            rec = self.sim.read()
            rec["obs"] = self.sim.observe()
            outs.append({k: v[:hi - lo] for k, v in rec.items()})
        return {k: np.concatenate([o[k] for o in outs], axis=0) for k in outs[0]}

    def reset(self, seed: int, *extra) -> dict:
        _no_extra("reset", extra)
        rec = self.sim.reset(seed)
        return {k: v[:1] for k, v in rec.items()}

    def reset_many(self, seeds, *extra) -> dict:
        """One batched reset per group of num_envs seeds (ManiSkill seeds each row from the list)."""
        _no_extra("reset_many", extra)
        seeds = [int(x) for x in np.asarray(seeds).reshape(-1)]
        outs = []
        for lo, hi in self._groups(len(seeds)):
            group = seeds[lo:hi] + [seeds[hi - 1]] * (self.num_envs - (hi - lo))
            rec = self.sim.reset(group)
            outs.append({k: v[:hi - lo] for k, v in rec.items()})
        return {k: np.concatenate([o[k] for o in outs], axis=0) for k in outs[0]}

    def close(self) -> None:
        self.sim.close()


def _no_extra(op: str, extra: tuple) -> None:
    """The protocol's extra reset arguments (Meta-World's setting) mean nothing to ManiSkill's GPU env."""
    if extra:
        raise ValueError(f"GpuExecutor.{op}: the ManiSkill GPU env takes no arguments after the seed, got {extra!r}")
