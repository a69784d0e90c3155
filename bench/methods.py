"""The five methods of the benchmark (paper.md 4.1, Table A1) as planners with one signature.

A planner maps ``(key, policy, world_model, state) -> (tokens int32[L, J], diagnostics)``: the plan
of L chunks that the runner executes (L = 1 for decoding, L = P for the planners), and a dict of
float scalars. Every planner is a module-level ``jax.jit`` function whose configuration is a traced
pytree argument (temperature, alpha are leaves), so it compiles once per (policy, world) shape and
is reused across settings, methods with the same shape, and episodes.

- decoding (baseline T=0.6, lt0.4, lt0.25): ``psmc.sample_chunk`` from the boundary observation;
- psmc: ``psmc.power_smc`` then ``psmc.select_plan`` (Algorithm A1);
- mh: ``psmc.mh_plan`` (Algorithm A2).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

import psmc

KINDS = ("decode", "psmc", "mh")


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One method: ``kind`` and its parameters (``temperature`` for decode, ``params`` the
    PowerSMCConfig / MHConfig fields for psmc / mh)."""

    name: str
    kind: str
    temperature: float | None = None
    params: tuple = ()  # sorted (field, value) pairs, hashable

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r} for method {self.name!r}")
        if self.kind == "decode" and not (self.temperature is not None and self.temperature > 0):
            raise ValueError(f"temperature must be > 0 for decoding method {self.name!r}, got {self.temperature!r}")
        self.config()  # validates the planner fields (ValueError naming the field)

    @classmethod
    def decoding(cls, name: str, temperature: float) -> "MethodSpec":
        return cls(name, "decode", temperature=float(temperature))

    @classmethod
    def power_smc(cls, name: str = "psmc", **fields) -> "MethodSpec":
        return cls(name, "psmc", params=tuple(sorted(fields.items())))

    @classmethod
    def mh(cls, name: str = "mh", **fields) -> "MethodSpec":
        return cls(name, "mh", params=tuple(sorted(fields.items())))

    def config(self):
        """The psmc.PowerSMCConfig / psmc.MHConfig of a planner (None for decoding)."""
        if self.kind == "psmc":
            return psmc.PowerSMCConfig(**dict(self.params))
        if self.kind == "mh":
            return psmc.MHConfig(**dict(self.params))
        return None

    @property
    def plan_chunks(self) -> int:
        """Chunks per plan: 1 for decoding, the planning horizon P for psmc / mh."""
        return 1 if self.kind == "decode" else int(self.config().horizon)

    def to_json(self) -> dict:
        cfg = self.config()
        fields = {} if cfg is None else {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
        if fields.get("schedule") == "ramp":  # the default: run folders from before the field stay resumable
            del fields["schedule"], fields["adaptive_ess"]
        return {"kind": self.kind, **({"temperature": self.temperature} if self.kind == "decode" else {}),
                **{k: (float(v) if isinstance(v, float) else v) for k, v in fields.items()}}


@jax.jit
def _decode_plan(key, policy, world, state, temperature):
    tokens = psmc.sample_chunk(key, policy, world.observe(state), temperature)
    return tokens[None], {}


@jax.jit
def _psmc_plan(key, policy, world, state, config):
    k_smc, k_select = jax.random.split(key)
    out = psmc.power_smc(k_smc, policy, world, state, config)
    plan = psmc.select_plan(k_select, out)
    n = out.log_weights.shape[0]
    diag = {
        "ess_min_frac": jnp.min(out.ess) / n,
        "resamplings": jnp.sum(out.resampled).astype(jnp.float32),
        "degenerate": jnp.asarray(out.degenerate, jnp.float32),
    }
    if config.schedule == "adaptive":  # static: the ramp's episode records stay as they were
        diag["final_exponent"] = out.exponents[-1]  # a_{P-1}: below alpha when the final correction did the rest
    return plan, diag


@jax.jit
def _mh_plan(key, policy, world, state, config):
    out = psmc.mh_plan(key, policy, world, state, config)
    return out.tokens, {"acceptance_rate": jnp.asarray(out.acceptance_rate, jnp.float32)}


Planner = Callable[[Any, Any, Any, Any], tuple[Any, dict]]


def planner_function(spec: MethodSpec) -> tuple[Callable, Any]:
    """(fn, params): the jitted planner of ``spec`` and its traced parameters (the temperature for
    decoding, the PowerSMCConfig / MHConfig otherwise), called as fn(key, policy, world, state, params).
    Whole-episode programs (bench.batched) call fn inside their own jit with params traced."""
    if spec.kind == "decode":
        return _decode_plan, jnp.float32(spec.temperature)
    return (_psmc_plan if spec.kind == "psmc" else _mh_plan), spec.config()


def make_planner(spec: MethodSpec) -> Planner:
    """The jitted planner of ``spec``: (key, policy, world_model, state) -> (int32[L, J], diagnostics)."""
    fn, params = planner_function(spec)
    return lambda key, policy, world, state: fn(key, policy, world, state, params)
