"""Small random tabular problems for the oracle tests (hypothesis strategies and builders)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from hypothesis import strategies as st

from policies.tabular import TabularPolicy
from psmc import exact
from worldmodels.discrete import TabularWorld


class Problem:
    """A tabular world + policy and its numpy tables for psmc.exact."""

    def __init__(self, logits: np.ndarray, transition: np.ndarray):
        self.logits = np.asarray(logits, dtype=np.float64)
        self.transition = np.asarray(transition, dtype=np.float64)
        self.num_states, self.num_slots, self.num_bins = self.logits.shape
        self.policy = TabularPolicy(jnp.asarray(self.logits, jnp.float32))
        self.world = TabularWorld.from_probs(self.transition, num_bins=self.num_bins)
        self.state0 = jnp.int32(0)

    def __repr__(self):
        return f"Problem(S={self.num_states}, J={self.num_slots}, B={self.num_bins})"


def random_problem(seed: int, num_states: int, num_slots: int, num_bins: int, logit_scale: float = 1.5) -> Problem:
    rng = np.random.default_rng(seed)
    chunks = num_bins ** num_slots
    logits = rng.normal(size=(num_states, num_slots, num_bins)) * logit_scale
    transition = rng.dirichlet(np.full(num_states, 0.7), size=(num_states, chunks))
    return Problem(logits, transition)


@st.composite
def problems(draw, max_outcomes: int = 64):
    """Hypothesis strategy: (Problem, horizon) with at most ``max_outcomes`` plans C**P."""
    num_states = draw(st.integers(2, 3))
    num_slots, num_bins = draw(st.sampled_from([(1, 2), (1, 3), (2, 2)]))
    chunks = num_bins ** num_slots
    horizon = draw(st.integers(1, 3).filter(lambda p: chunks ** p <= max_outcomes))
    seed = draw(st.integers(0, 2**31 - 1))
    return random_problem(seed, num_states, num_slots, num_bins), horizon


def future_matters_problem() -> Problem:
    """A world where the future correction of A.1 reverses the local preference.

    From state 0 the policy mildly prefers chunk 0, which leads to state 1 where the policy is
    diffuse (little powered mass); chunk 1 leads to state 2 where the policy is confident.
    Low-temperature decoding keeps preferring chunk 0; the power target prefers chunk 1.
    """
    logits = np.array([[[0.2, 0.0]], [[0.0, 0.0]], [[4.0, 0.0]]])
    transition = np.zeros((3, 2, 3))
    transition[0, 0, 1] = 1.0
    transition[0, 1, 2] = 1.0
    transition[1, :, 1] = 1.0
    transition[2, :, 2] = 1.0
    return Problem(logits, transition)


def histogram_tolerance(log_p: np.ndarray, draws: float, bias: float = 0.0, sigmas: float = 3.0) -> float:
    """TV tolerance for the empirical law of ``draws`` independent draws from log pmf ``log_p``.

    Each outcome's frequency has standard deviation sqrt(p (1 - p) / n); allowing ``sigmas`` of them
    per outcome, TV = 0.5 sum_k |p_hat_k - p_k| <= 0.5 sum_k sigmas * sd_k (+ ``bias``, a TV-scale
    bound on a known systematic shift of the draws' law, e.g. 0.5 sum_k |b_k| / N of
    ``smc_asymptotics``). The sum of |deviations| has mean sqrt(2/pi) sum sd_k and sd at most
    sqrt(1 - 2/pi) sum sd_k, so 3 sum sd_k is >= 3.6 of its sd above its mean. ``draws`` is the
    nominal number of draws, never an effective sample size read off a sampler.
    """
    p = np.exp(log_p)
    return bias + 0.5 * sigmas * float(np.sum(np.sqrt(p * (1 - p) / draws)))


def neighbour_laws(problem: Problem, horizon: int, alpha: float, target: str = "policy",
                   top_k: int | None = None, spread: float = 0.75) -> dict[str, np.ndarray]:
    """The wrong laws a broken sampler lands on, as log pmfs over plans: low-temperature decoding at
    T = 1 / alpha (no future correction, A.1; identical to the target when P = 1 with target
    "policy", so left out there) and the target at alpha -/+ ``spread``."""
    out = {}
    if horizon > 1 or target == "full":
        out[f"decoding T=1/{alpha:g}"] = exact.decoding_plan_distribution(
            problem.logits, problem.transition, 0, horizon, 1.0 / alpha, top_k)
    for a in (alpha - spread, alpha + spread):
        if a > 0:
            out[f"alpha={a:g}"] = exact.power_target(problem.logits, problem.transition, 0, horizon, a, target, top_k)[0]
    return out


def weakest_neighbour(tol: float, log_p: np.ndarray, neighbours: dict[str, np.ndarray]) -> tuple[str, float] | None:
    """(name, TV) of a neighbour the TV test with tolerance ``tol`` cannot exclude, or None.

    A sampler of a neighbour has a histogram within ``tol`` of that neighbour, so it lands >= d - tol
    from the target, which exceeds tol (the test fails, as it should) iff d > 2 tol.
    """
    for name, log_q in neighbours.items():
        d = exact.total_variation(log_p, log_q, q_is_log=True)
        if not 2 * tol < d:
            return name, d
    return None


def assert_tolerance_has_power(tol: float, log_p: np.ndarray, neighbours: dict[str, np.ndarray]) -> None:
    """Fails unless a sampler of every neighbour would fail the TV test (``weakest_neighbour``)."""
    weak = weakest_neighbour(tol, log_p, neighbours)
    assert weak is None, f"tolerance {tol:.4f} cannot tell the target from {weak[0]} (TV {weak[1]:.4f})"
