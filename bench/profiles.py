"""Run profiles: the paper's configuration (Table A1) and scaled-down ones, each with its scale
printed in every table header.

``paper``: 128 episodes per setting and method; baseline T=0.6, lt0.4, lt0.25; psmc N=64, P=10,
alpha=2.5, kappa=0.5, 7 ramping chunks, ESS check every 2 chunks; mh P=B=10, M=64, alpha=2.5,
T=0.6; planners replan every P=10 chunks (one plan per 80-step episode, as in the paper).
``quick``: what ``make bench`` runs: all settings and methods at Table A1 settings with a quarter of
the episodes (32); on the 2-core CPU it runs in about 90 s (docs/benchmark.md).
Every profile also defines ``mh-alpha4`` (Appendix J's supplementary MH sweep: alpha = 4.0) and
``psmc-adaptive`` (Power-SMC with the adaptive exponent schedule, psmc.schedule, target conditional
ESS 0.5; the other fields those of ``psmc``), run only when named in --methods.
``smoke``: a seconds-long plumbing check (2 episodes, 8 particles, 4 MH moves); not a result.
"""
from __future__ import annotations

import dataclasses

import psmc
from bench.methods import MethodSpec


@dataclasses.dataclass(frozen=True)
class Profile:
    name: str
    episodes: int                  # episodes per setting and method
    methods: tuple                 # MethodSpec: baseline, lt0.4, lt0.25, mh, psmc
    replan_every: int              # chunks executed per plan (planners); decoding replans every chunk
    note: str                      # the scale, printed in every table header
    optional: tuple = ()           # MethodSpec run only when named in --methods (e.g. Appendix J's MH)

    def method(self, name: str) -> MethodSpec:
        for m in self.methods + self.optional:
            if m.name == name:
                return m
        raise KeyError(name)

    def with_horizon(self, horizon: int) -> "Profile":
        """The profile with every planner's horizon set to ``horizon`` chunks (the rest of its
        configuration scaled with it): psmc's ramp ends at the same fraction of the plan,
        ``ramp_chunks = ceil(R * horizon / P)`` (the paper's 7 of 10), never more than R; mh's block
        is the whole plan when it was (B = P), else ``min(B, horizon)`` (the configs' ``with_horizon``).
        Decoding is unchanged."""
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
            raise ValueError(f"horizon: expected a positive int, got {horizon!r}")

        def replaced(m: MethodSpec) -> MethodSpec:
            if m.kind == "decode":
                return m
            scaled = m.config().with_horizon(horizon)
            f = dict(m.params, horizon=horizon)
            if m.kind == "psmc":
                f["ramp_chunks"] = scaled.ramp_chunks
            else:
                f["block_size"] = scaled.block_size
            return dataclasses.replace(m, params=tuple(sorted(f.items())))

        return dataclasses.replace(self, methods=tuple(map(replaced, self.methods)),
                                   optional=tuple(map(replaced, self.optional)),
                                   replan_every=min(self.replan_every, horizon))

    @property
    def method_names(self) -> tuple[str, ...]:
        """The default selection, in table order."""
        return tuple(m.name for m in self.methods)

    @property
    def all_method_names(self) -> tuple[str, ...]:
        """Every method the profile defines (default ones, then optional ones)."""
        return tuple(m.name for m in self.methods + self.optional)


def decoders() -> tuple:
    """The three decoding methods of every benchmark: baseline T = 0.6, lt0.4, lt0.25 (paper.md 4.1)."""
    return (MethodSpec.decoding("baseline", 0.6), MethodSpec.decoding("lt0.4", 0.4),
            MethodSpec.decoding("lt0.25", 0.25))


def _methods(psmc_fields: dict, mh_fields: dict) -> tuple:
    return decoders() + (MethodSpec.mh("mh", **mh_fields), MethodSpec.power_smc("psmc", **psmc_fields))


def _defaults(config_class, names: tuple) -> dict:
    """The named fields' defaults of a psmc config class: Table A1 lives there, once."""
    return {f.name: f.default for f in dataclasses.fields(config_class) if f.name in names}


PAPER_PSMC = _defaults(psmc.PowerSMCConfig, ("num_particles", "horizon", "alpha", "ess_threshold", "ramp_chunks",
                                             "resample_every"))
PAPER_MH = _defaults(psmc.MHConfig, ("horizon", "block_size", "num_steps", "alpha", "temperature"))

ADAPTIVE = dict(schedule="adaptive", adaptive_ess=0.5)


def _optional(psmc_fields: dict, mh_fields: dict) -> tuple:
    """Run only when named: Appendix J's supplementary MH at alpha = 4.0 (Table A1, last block), the adaptive psmc."""
    return (MethodSpec.mh("mh-alpha4", **dict(mh_fields, alpha=4.0)),
            MethodSpec.power_smc("psmc-adaptive", **psmc_fields, **ADAPTIVE))


OPTIONAL = _optional(PAPER_PSMC, PAPER_MH)


def table_a1(name: str, episodes: int, note: str, optional: tuple = ()) -> Profile:
    """A profile of the five methods at Table A1's settings (decoding, mh, psmc), the planners replanning
    every P = 10 chunks, at ``episodes`` per setting and method."""
    return Profile(name=name, episodes=episodes, methods=_methods(PAPER_PSMC, PAPER_MH), replan_every=10, note=note,
                   optional=optional)


PAPER = table_a1("paper", 128, "paper scale: 128 episodes per setting and method, Table A1 settings", OPTIONAL)

QUICK_EPISODES = 32
QUICK = table_a1("quick", QUICK_EPISODES, f"quick scale: {QUICK_EPISODES} episodes per setting and method (paper: 128), "
                 "methods at Table A1 settings", OPTIONAL)

SMOKE_PSMC = dict(PAPER_PSMC, num_particles=8)
SMOKE_MH = dict(PAPER_MH, num_steps=4)
SMOKE = Profile(
    name="smoke",
    episodes=2,
    methods=_methods(SMOKE_PSMC, SMOKE_MH),
    replan_every=10,
    note=(f"smoke scale (a plumbing check, not a result): 2 episodes per setting and method, "
          f"psmc N={SMOKE_PSMC['num_particles']}, mh M={SMOKE_MH['num_steps']}"),
    optional=_optional(SMOKE_PSMC, SMOKE_MH),
)

PROFILES = {p.name: p for p in (QUICK, PAPER, SMOKE)}

# The simulator benchmarks' (ManiSkill, Meta-World) plumbing check: the planners as small as they go.
SIMULATOR_SMOKE = Profile(
    name="smoke", episodes=2,
    methods=_methods(dict(PAPER_PSMC, num_particles=4), dict(PAPER_MH, num_steps=2)),
    replan_every=10,
    note="smoke scale (a plumbing check, not a result): 2 episodes, psmc N=4, mh M=2",
)
