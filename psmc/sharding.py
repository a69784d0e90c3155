"""Power-SMC with its particle axis sharded over a device mesh (``jax.sharding``): the path to
multi-GPU planning. No change to the sampler: ``power_smc`` is jitted with the particle axis of its
outputs laid out over a 1-d mesh axis ``"particles"`` (each device holds N / D particles); XLA's
SPMD partitioner (GSPMD) propagates that layout into the chunk loop, so the per-particle work
(policy forward passes, world steps, weight updates) runs on each device's own particles, and the
few cross-particle steps (logsumexp / ESS of the weights, the resampling's cumulative sum and
ancestor gather, the final backtracking of plans) become collectives. Resampling is global (an
ancestor may live on another device), exactly as on one device.

Same plan for the same key as on one device: the program computes the same function (GSPMD is a
layout change, not an approximation); reductions over the sharded axis may sum in another order, so
float weights can differ in the last bits (tested: plans equal and weights within float tolerance
on 2 CPU devices, ``--xla_force_host_platform_device_count=2``).

Usage::

    mesh = psmc.sharding.particle_mesh()            # all devices, or particle_mesh(2)
    out = psmc.sharding.sharded_power_smc(key, policy, world, state0, config, mesh)
    plan = psmc.select_plan(k_select, out)

``num_particles`` must be a multiple of the mesh size. The inputs are replicated on every device;
alpha and ess_threshold stay traced (one compile per mesh and shape).
"""
from __future__ import annotations

import functools
from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from psmc.config import PowerSMCConfig
from psmc.keys import check_key
from psmc.smc import SMCOutput, power_smc

PARTICLE_AXIS = "particles"


def particle_mesh(num_devices: int | None = None, devices: Sequence[Any] | None = None) -> Mesh:
    """A 1-d mesh with axis ``"particles"`` over ``devices`` (default: the first ``num_devices`` of
    ``jax.devices()``, all of them when None)."""
    devices = list(jax.devices() if devices is None else devices)
    if num_devices is not None:
        if isinstance(num_devices, bool) or not isinstance(num_devices, int) or num_devices < 1:
            raise ValueError(f"num_devices must be an int >= 1, got {num_devices!r}")
        if num_devices > len(devices):
            raise ValueError(f"num_devices={num_devices} exceeds the {len(devices)} devices available")
        devices = devices[:num_devices]
    if not devices:
        raise ValueError("devices: at least one device is needed")
    return Mesh(np.array(devices), (PARTICLE_AXIS,))


def output_shardings(mesh: Mesh) -> SMCOutput:
    """The layout of an ``SMCOutput``: particle axes over ``"particles"`` (tokens [N, P, J],
    log_weights [N], final_states leaves [N, ...] on axis 0; ancestors and incremental_log_weights
    [P, N] on axis 1), the per-chunk scalars and the evidence replicated."""
    rows = NamedSharding(mesh, PartitionSpec(PARTICLE_AXIS))
    cols = NamedSharding(mesh, PartitionSpec(None, PARTICLE_AXIS))
    rep = NamedSharding(mesh, PartitionSpec())
    return SMCOutput(tokens=rows, log_weights=rows, log_evidence=rep, ess=rep, resampled=rep, ancestors=cols,
                     degenerate=rep, final_states=rows, incremental_log_weights=cols, log_evidence_increments=rep,
                     exponents=rep)


@functools.lru_cache(maxsize=None)
def _sharded(mesh: Mesh):
    return jax.jit(power_smc, out_shardings=output_shardings(mesh))


def sharded_power_smc(key: jax.Array, policy: Any, world: Any, state0: Any, config: PowerSMCConfig,
                      mesh: Mesh | None = None) -> SMCOutput:
    """``power_smc`` (Algorithm A1) with the particle axis sharded over ``mesh`` (default: all
    devices); the output's particle axes stay sharded (see ``output_shardings``)."""
    check_key(key)
    mesh = particle_mesh() if mesh is None else mesh
    if not isinstance(config, PowerSMCConfig):
        raise ValueError(f"config must be a psmc.PowerSMCConfig, got {type(config).__name__}")
    if PARTICLE_AXIS not in mesh.axis_names:
        raise ValueError(f"mesh must have an axis named {PARTICLE_AXIS!r}, got {mesh.axis_names}")
    size = mesh.shape[PARTICLE_AXIS]
    if config.num_particles % size:
        raise ValueError(f"num_particles ({config.num_particles}) must be a multiple of the mesh's "
                         f"{PARTICLE_AXIS!r} axis ({size} devices)")
    replicated = NamedSharding(mesh, PartitionSpec())
    args = jax.device_put((key, policy, world, state0, config), replicated)
    return _sharded(mesh)(*args)
