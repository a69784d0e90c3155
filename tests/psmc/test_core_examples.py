"""Fixed core examples that exercise everything at once: P = 3 and 4 tabular
problems that resample at every check while the alpha ramp is still running (R > the first
resampling chunk), the policy and the full target, an incomplete ramp (R > P, so the final
correction to alpha does the work), top-k, and each resampling scheme through ``power_smc``.

Each example checks the run-pooled weighted plan histogram against ``psmc.exact`` and the evidence
against the exact Z, with tolerances derived from the nominal N and the known law
(``smc_asymptotics``: the multinomial-resampling CLT variance and O(1/N) bias by enumeration), and
first asserts that the tolerance can tell the target from its nearest wrong neighbours
(low-temperature decoding at 1/alpha, the target at alpha -/+ 0.75). kappa = 0.999 makes every check
resample (the limiting ESS / N is below 0.99 at every check of these examples, asserted), so the
schedule the tolerance assumes is the one every run follows (also asserted).
"""
from typing import NamedTuple

import jax
import numpy as np
import pytest

import psmc
from psmc import exact
from tests.helpers.smc_asymptotics import asymptotics, evidence_tolerance, limiting_schedules, tv_tolerance
from tests.helpers.tabular_problems import assert_tolerance_has_power, neighbour_laws, random_problem

PARTICLES, RUNS, KAPPA = 1024, 256, 0.999


class Case(NamedTuple):
    problem: tuple  # random_problem(seed, S, J, B)
    horizon: int
    alpha: float
    ramp_chunks: int
    resample_every: int
    target: str = "policy"
    top_k: int | None = None
    resampling: str = "systematic"

    def config(self) -> psmc.PowerSMCConfig:
        return psmc.PowerSMCConfig(num_particles=PARTICLES, horizon=self.horizon, alpha=self.alpha,
                                   ess_threshold=KAPPA, ramp_chunks=self.ramp_chunks,
                                   resample_every=self.resample_every, target=self.target, top_k=self.top_k,
                                   resampling=self.resampling)


# Seeds chosen (by computing tolerances and neighbour distances only, never by running the
# sampler) so that every neighbour lies > 2 tolerances from the target.
CASES = {
    **{f"P4-policy-ramp3-every1-{scheme}": Case((2, 3, 1, 3), 4, 2.5, 3, 1, resampling=scheme)
       for scheme in ("systematic", "stratified", "multinomial")},
    "P3-full-ramp2-every1": Case((1, 3, 2, 2), 3, 2.5, 2, 1, target="full"),
    "P3-policy-incomplete-ramp8-every2": Case((2, 3, 1, 3), 3, 4.0, 8, 2),
    "P4-full-top2-ramp3-every1": Case((4, 3, 1, 3), 4, 2.5, 3, 1, target="full", top_k=2),
}


def run_many(problem, config, runs=RUNS, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), runs)
    fn = jax.jit(jax.vmap(lambda k: psmc.power_smc(k, problem.policy, problem.world, problem.state0, config)))
    return fn(keys)


@pytest.mark.parametrize("name", list(CASES))
def test_core_example_matches_the_exact_target_and_evidence(name):
    case = CASES[name]
    problem = random_problem(*case.problem)
    args = (problem, case.horizon, case.alpha, case.ramp_chunks)
    schedules = limiting_schedules(*args, case.resample_every, KAPPA, case.target, case.top_k)
    assert len(schedules) == 1, schedules
    schedule = schedules[0]
    law = asymptotics(*args, schedule, case.target, case.top_k)
    checks = [(m + 1) % case.resample_every == 0 for m in range(case.horizon)]
    assert list(schedule) == checks, "the example should resample at every check"
    assert case.ramp_chunks > checks.index(True) + 1, "the ramp should still run after the first resampling"
    log_p, log_z = exact.power_target(problem.logits, problem.transition, 0, case.horizon, case.alpha, case.target,
                                      case.top_k)
    np.testing.assert_allclose(np.exp(law.log_target), np.exp(log_p), atol=1e-12)
    tol = tv_tolerance([law], PARTICLES, RUNS)
    assert_tolerance_has_power(tol, log_p, neighbour_laws(problem, case.horizon, case.alpha, case.target, case.top_k))

    out = run_many(problem, case.config())
    flags = np.asarray(out.resampled)
    assert np.all(flags == np.array(schedule)[None]), flags.mean(0)
    hist = exact.weighted_plan_histogram(np.asarray(out.tokens), np.asarray(out.log_weights), problem.num_bins)
    if case.top_k is not None:
        assert np.all(hist[np.exp(log_p) == 0] == 0), "a plan off the top-k support has weight"
    tv = exact.total_variation(log_p, hist)
    assert tv < tol, (name, tv, tol)
    # exp(log_evidence) is unbiased for Z; its run mean has sd sigma_Z / sqrt(N runs) (4 sd).
    z_ratio = np.exp(np.asarray(out.log_evidence, np.float64) - log_z)
    assert abs(z_ratio.mean() - 1.0) < evidence_tolerance([law], PARTICLES, RUNS), (name, z_ratio.mean())
