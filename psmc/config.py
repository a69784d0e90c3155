"""Sampler configurations: frozen, validated, and JAX pytrees (API.md "Sampler core").

Fields that fix shapes or code paths are static (pytree aux data); numbers that may vary between
calls (alpha, ess_threshold, temperature) are traced leaves, so ``jax.jit(psmc.power_smc)`` compiles
once and a new alpha does not retrace. Built from Python numbers a config is also hashable, so
``jax.jit(..., static_argnames="config")`` works too (then each alpha compiles anew).
Validation runs on construction with concrete values; unflattening (with tracers under jit/vmap)
skips it. A traced field may hold an array (a vmapped axis of configs); where a planner runs, it must be
a scalar (``check_traced_scalars``, called by ``psmc.smc.init``, ``mh_plan``; ``sample_chunk`` checks its
temperature the same way).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

TARGETS = ("policy", "full")
SCHEDULES = ("ramp", "adaptive")
RESAMPLING_SCHEMES = ("systematic", "stratified", "multinomial")


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, jax.core.Tracer)


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")


def _check_real(name: str, value: Any, low: float, high: float, low_open: bool, high_open: bool = False) -> None:
    """Checks a concrete real (scalar or array of them) lies in the stated interval and is finite."""
    if not _is_concrete(value):
        return
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    too_low = np.any(arr <= low) if low_open else np.any(arr < low)
    too_high = np.any(arr >= high) if high_open else np.any(arr > high)
    if too_low or too_high:
        lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
        raise ValueError(f"{name} must lie in {lo}{low}, {high}{hi}, got {value!r}")


def _check_scalar(name: str, value: Any) -> None:
    """ValueError naming ``name`` unless ``value`` is a scalar (traced or not: its shape is known at trace time).

    A config may hold arrays (a vmapped axis of configs); where a planner runs, each value is one number.
    """
    if np.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar where the planner runs, got shape {np.shape(value)}; to run "
                         "several values, jax.vmap over them (a function of one value, or a config whose traced "
                         "fields all share that leading axis)")


def check_traced_scalars(config: Any) -> None:
    """``_check_scalar`` on each traced field of a sampler config (alpha, ess_threshold, ...), named config.<field>."""
    for name in type(config).traced_fields:
        _check_scalar(f"config.{name}", getattr(config, name))


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def _check_top_k(value: Any) -> None:
    if value is not None:
        _check_int("top_k", value, 1)


def _register_config(cls, leaf_fields: tuple[str, ...]):
    """Registers a frozen dataclass as a pytree whose ``leaf_fields`` are children, the rest static."""
    names = tuple(f.name for f in dataclasses.fields(cls))
    static_fields = tuple(n for n in names if n not in leaf_fields)

    def flatten(cfg):
        children = tuple(getattr(cfg, n) for n in leaf_fields)
        aux = tuple(getattr(cfg, n) for n in static_fields)
        return children, aux

    def unflatten(aux, children):
        cfg = object.__new__(cls)
        for n, v in zip(leaf_fields, children):
            object.__setattr__(cfg, n, v)
        for n, v in zip(static_fields, aux):
            object.__setattr__(cfg, n, v)
        return cfg

    jax.tree_util.register_pytree_node(cls, flatten, unflatten)
    cls.traced_fields = leaf_fields
    return cls


@dataclasses.dataclass(frozen=True)
class PowerSMCConfig:
    """Chunk-level Power-SMC (Algorithm A1). Defaults are paper.md Table A1.

    num_particles N, horizon P (chunks), alpha (final power exponent), ess_threshold kappa,
    ramp_chunks R (a_m = 1 + (alpha - 1) min(m + 1, R) / R; R = 0 means a_m = alpha), resample_every
    D (ESS checked after chunks m + 1 = D, 2D, ...), target "policy" (3.1) or "full" (A.2),
    top_k (proposal truncation; the target then lives on the truncated support), resampling
    scheme ("systematic" as in the paper, or "stratified" / "multinomial"), schedule "ramp" (the
    fixed ramp above, the default) or "adaptive" (``psmc.schedule.adaptive_next_exponent``: each
    exponent the largest in [a_{m-1}, alpha] whose reweighting keeps the conditional ESS >=
    adaptive_ess * N; ramp_chunks is then unused), adaptive_ess (traced, like ess_threshold).
    """

    num_particles: int = 64
    horizon: int = 10
    alpha: Any = 2.5
    ess_threshold: Any = 0.5
    ramp_chunks: int = 7
    resample_every: int = 2
    target: str = "policy"
    top_k: int | None = None
    resampling: str = "systematic"
    schedule: str = "ramp"
    adaptive_ess: Any = 0.5

    def __post_init__(self):
        _check_int("num_particles", self.num_particles, 1)
        _check_int("horizon", self.horizon, 1)
        _check_real("alpha", self.alpha, 0.0, math.inf, low_open=True, high_open=True)
        _check_real("ess_threshold", self.ess_threshold, 0.0, 1.0, low_open=False)
        _check_int("ramp_chunks", self.ramp_chunks, 0)
        _check_int("resample_every", self.resample_every, 1)
        _check_choice("target", self.target, TARGETS)
        _check_top_k(self.top_k)
        _check_choice("resampling", self.resampling, RESAMPLING_SCHEMES)
        _check_choice("schedule", self.schedule, SCHEDULES)
        _check_real("adaptive_ess", self.adaptive_ess, 0.0, 1.0, low_open=True, high_open=True)

    def with_horizon(self, horizon: int) -> "PowerSMCConfig":
        """This configuration over ``horizon`` chunks, its ramp ending at the same fraction of the plan:
        ramp_chunks = min(R, ceil(R * horizon / P)) (Table A1's 7 of 10 chunks: ceil(0.7 horizon))."""
        _check_int("horizon", horizon, 1)
        ramp = min(self.ramp_chunks, math.ceil(self.ramp_chunks * horizon / self.horizon))
        return dataclasses.replace(self, horizon=horizon, ramp_chunks=ramp)


@dataclasses.dataclass(frozen=True)
class MHConfig:
    """Suffix-regeneration Metropolis-Hastings (Algorithm A2). Defaults are paper.md Table A1.

    horizon P (chunks), block_size B, num_steps M (MH moves per block), alpha (power exponent),
    temperature beta (proposal temperature), target "policy" (Appendix B's implemented ratio) or
    "full" (Delta_full), top_k (proposal truncation, as for PowerSMCConfig).
    """

    horizon: int = 10
    block_size: int = 10
    num_steps: int = 64
    alpha: Any = 2.5
    temperature: Any = 0.6
    target: str = "policy"
    top_k: int | None = None

    def __post_init__(self):
        _check_int("horizon", self.horizon, 1)
        _check_int("block_size", self.block_size, 1)
        _check_int("num_steps", self.num_steps, 0)
        _check_real("alpha", self.alpha, 0.0, math.inf, low_open=True, high_open=True)
        _check_real("temperature", self.temperature, 0.0, math.inf, low_open=True, high_open=True)
        _check_choice("target", self.target, TARGETS)
        _check_top_k(self.top_k)

    def with_horizon(self, horizon: int) -> "MHConfig":
        """This configuration over ``horizon`` chunks: the block is the whole plan if it was (B = P),
        else min(B, horizon)."""
        _check_int("horizon", horizon, 1)
        block = horizon if self.block_size == self.horizon else min(self.block_size, horizon)
        return dataclasses.replace(self, horizon=horizon, block_size=block)


_register_config(PowerSMCConfig, ("alpha", "ess_threshold", "adaptive_ess"))
_register_config(MHConfig, ("alpha", "temperature"))
