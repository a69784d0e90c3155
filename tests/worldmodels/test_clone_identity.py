"""The clone identity (paper.md's setting): in a clone world model an imagined plan
sampled at temperature T IS closed-loop decoding at T, so Power-SMC with N = 1 particle has the
success law of decoding at T = 1 / alpha (and alpha = 1 that of decoding at T = 1).

Why it holds. With N = 1 there is one particle: the ESS is always 1 = N >= kappa N, a resampling
of one particle returns it, and the selected plan is that particle's. Its chunk m is drawn from
the tempered proposal ``a_m * logits`` (psmc/smc.py ``propose_chunk``) of the policy at the
imagined boundary observation, i.e. at temperature 1 / a_m; with ``ramp_chunks = 0`` every
``a_m = alpha`` (psmc/schedule.py). In the clone the imagined world IS the environment restored to
the real state with its random stream (worldmodels/clone.py): executing the plan reproduces the
imagined chunks, states and observations exactly (bit for bit:
tests/worldmodels/test_clone.py::test_clone_executed_plan_reaches_the_imagined_final_state_bit_for_bit).
So the executed episode draws chunk m from the policy at 1 / alpha given the real observation at
boundary m, which is closed-loop decoding at T = 1 / alpha. (With the paper's ramp R = 7 the same
argument gives decoding at the chunk-dependent temperatures 1 / a_m instead.)

Exact per episode or only in law? Only in law. For the same episode keys (same initial state and
environment stream) the two methods draw their tokens from different keys: decoding samples chunk
m with the runner's planner key of boundary m, Power-SMC all ten chunks from splits of the key of
boundary 0 (and ``a * z`` is not bit-equal to ``z / (1 / a)`` in float32). So the tokens differ,
and the test compares laws.

The test. Episodes i = 0..E-1 of two settings (training, where success is near its ceiling, and
unseen_position, where it is not) run with both methods on the same keys (``bench.batched``, bit for
bit the serial runner's episodes), giving pairs (X_i, Y_i) of success-once indicators. Given episode
i's initial state and environment stream the two are independent draws of the same law under the
identity, so P(X=1, Y=0) = P(X=0, Y=1) in every episode: conditional on the number of discordant
pairs n_d, the count n_10 is exactly Binomial(n_d, 1/2) (McNemar's sign test; episodes are
independent, the token keys are independent pseudo-random streams). The test asserts the exact
two-sided p-value >= 1e-3 (a false alarm rate of 1e-3 per comparison were the keys drawn at
random; they are fixed, so the outcome is deterministic). Its power is asserted in the test: the
same rule must reject decoding at T = alpha (the "alpha not inverted" neighbour). Measured (256
episodes per setting, trained policy, loaded machine): decoding at 0.4 / 1.0 / 2.5 succeeds 0.984 /
0.945 / 0.559 (training) and 0.730 / 0.719 / 0.375 (unseen_position); N = 1 at alpha = 2.5 / 1.0:
0.961 / 0.945 and 0.730 / 0.680; the resampled world model with N = 1 (an open-loop plan imagined
under other noise): 0.812 and 0.609.

Result at 512 episode pairs (256 per setting, the earlier size): N = 1 alpha = 2.5 vs decoding T = 0.4: n_10 / n_01 = 16 / 22,
p = 0.42 (success 0.846 / 0.857); alpha = 1 vs T = 1: 29 / 39, p = 0.27 (0.813 / 0.832); the power
check, alpha = 2.5 vs T = 2.5: 204 / 10, p = 4e-48. Caught (planted in a copy): the resampled world
model in place of the clone (alpha = 2.5 vs T = 0.4: 11 / 86, p = 1e-15; alpha = 1 vs T = 1:
22 / 133, p = 1e-20), the proposal exponent 1 / alpha instead of alpha (N = 1 then matches decoding
at T = alpha: 92 / 90, p = 0.94, and fails the first comparison). Not caught by this success
test, because this policy's success barely depends on T in [0.4, 1] (0.857 / 0.832): a proposal
at T = 1 instead of 1 / alpha. That bug leaves the target intact (the weights a log q - log q_beta
still correct it, so no psmc exact-law test fails: checked, tests/psmc/test_core_examples.py
passes with it) and changes only the N = 1 law; the tabular test below catches it exactly.

The trained toy policy is needed for power (an untrained head never succeeds): the suite's
``toy_policy`` fixture (tests/conftest.py) trains it once per run and shares it, so the test always runs. Cost: two compilations (decoding, psmc N = 1 whole
episodes), 47-92 s measured under a load of 11 (an estimated ~15 s idle).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import jax

import psmc
from bench.batched import run_batch
from bench.methods import MethodSpec
from bench.runner import episode_keys
from worldmodels import toy
from psmc import exact
from worldmodels.clone import clonable, planner_world


SETTINGS = ("training", "unseen_position")
EPISODES = 128  # per setting (256 pairs): the power case stays at p ~ 1e-20 (below), the identity cases are exact tests
ALPHA = 2.5
P_MIN = 1e-3


def sign_test_p(x: np.ndarray, y: np.ndarray) -> tuple[float, int, int]:
    """Exact two-sided McNemar p-value of paired 0/1 outcomes: n_10 ~ Binomial(n_10 + n_01, 1/2)."""
    n10 = int(np.sum((x == 1) & (y == 0)))
    n01 = int(np.sum((x == 0) & (y == 1)))
    n = n10 + n01
    tail = sum(math.comb(n, k) for k in range(min(n10, n01) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail), n10, n01


def _success_once(spec, policy, world_model="clone"):
    """int[len(SETTINGS) * EPISODES]: success at some step of episodes 0..E-1 of every setting."""
    out = []
    for setting in SETTINGS:
        env = clonable(toy.make_world(setting))
        keys = [episode_keys(0, setting, e, env.num_chunks) for e in range(EPISODES)]
        replan = 1 if spec.kind == "decode" else spec.plan_chunks  # decoding replans every chunk
        records, _ = run_batch(spec, env, policy, keys, replan_every=replan, episode_steps=env.episode_steps,
                               model_world=planner_world(env, world_model))
        out += [max(r["success"]) for r in records]
    return np.asarray(out)


def _one_particle(alpha):
    return MethodSpec.power_smc(f"psmc-n1-a{alpha:g}", num_particles=1, horizon=10, alpha=alpha,
                                ess_threshold=0.5, ramp_chunks=0, resample_every=2)


@pytest.mark.slow
def test_power_smc_with_one_particle_in_a_clone_is_decoding_at_one_over_alpha(toy_policy):
    policy = toy_policy
    decode = {t: _success_once(MethodSpec.decoding(f"T{t:g}", t), policy) for t in (1 / ALPHA, 1.0, ALPHA)}
    psmc = {a: _success_once(_one_particle(a), policy) for a in (ALPHA, 1.0)}
    results = {}
    for name, x, y in (("N=1 alpha=2.5 vs decoding T=0.4", psmc[ALPHA], decode[1 / ALPHA]),
                       ("N=1 alpha=1 vs decoding T=1", psmc[1.0], decode[1.0]),
                       ("power: N=1 alpha=2.5 vs decoding T=2.5", psmc[ALPHA], decode[ALPHA])):
        results[name] = sign_test_p(x, y) + (float(x.mean()), float(y.mean()))
    identity = list(results)[:2]
    for name in identity:
        assert results[name][0] >= P_MIN, (name, results)
    # power: the same rule rejects the nearest wrong neighbour with a success law of its own
    assert results["power: N=1 alpha=2.5 vs decoding T=2.5"][0] < P_MIN, results


def test_sign_test_p_value():
    # n_10 = 0 of n = 10 discordant pairs: p = 2 / 2^10; balanced: 1
    x, y = np.array([0] * 10 + [1, 1]), np.array([1] * 10 + [1, 1])
    assert sign_test_p(x, y)[0] == pytest.approx(2 / 1024)
    assert sign_test_p(np.array([1, 0, 1, 0]), np.array([0, 1, 0, 1]))[0] == 1.0
    assert sign_test_p(np.array([1, 1]), np.array([1, 1]))[0] == 1.0


@pytest.mark.parametrize("alpha", [2.5, 1.0])
def test_one_particle_plan_law_is_decoding_at_one_over_alpha_on_a_tabular_world(alpha):
    """The sampler half of the identity, exactly and for any policy (no trained policy needed): on a
    tabular problem (3 states, 3 bins, P = 3: 27 plans) the plan of Power-SMC with N = 1 and no ramp
    is drawn from the proposal at every chunk, i.e. its law is that of decoding at T = 1 / alpha
    along the imagined path (``psmc.exact.decoding_plan_distribution``), whatever the weights say.
    (In a clone the imagined path is the executed one, so this is the closed-loop law there.)
    8000 independent runs; TV tolerance ``histogram_tolerance`` (3 sd per plan, nominal draws), and
    it must exclude decoding at T = 1 and T = alpha (alpha = 2.5) or T = 0.4 (alpha = 1) and the
    power target itself. Catches a proposal at another temperature than 1 / alpha (e.g. T = 1: the
    weights still correct it for large N, so the psmc exact-law tests cannot see it; only N = 1 can)."""
    from tests.helpers.tabular_problems import assert_tolerance_has_power, histogram_tolerance, random_problem

    # seed chosen by computing tolerances and neighbour distances only, never by running the sampler
    problem = random_problem(4, 3, 1, 3)
    horizon, runs = 3, 8000
    config = psmc.PowerSMCConfig(num_particles=1, horizon=horizon, alpha=alpha, ess_threshold=0.5, ramp_chunks=0,
                                 resample_every=1)
    log_p = exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon, 1.0 / alpha, None)
    tol = histogram_tolerance(log_p, runs)
    wrong = {f"decoding T={t:g}": exact.decoding_plan_distribution(problem.logits, problem.transition, 0, horizon,
                                                                    t, None)
             for t in ((1.0, alpha) if alpha != 1.0 else (0.4, 2.5))}
    if alpha != 1.0:
        wrong["power target"] = exact.power_target(problem.logits, problem.transition, 0, horizon, alpha, "policy",
                                                   None)[0]
    assert_tolerance_has_power(tol, log_p, wrong)

    def plan(key):
        k_smc, k_select = jax.random.split(key)
        out = psmc.power_smc(k_smc, problem.policy, problem.world, problem.state0, config)
        return psmc.select_plan(k_select, out)

    plans = jax.jit(jax.vmap(plan))(jax.random.split(jax.random.PRNGKey(11), runs))
    hist = np.bincount(exact.plan_index(np.asarray(plans), problem.num_bins), minlength=np.size(log_p)) / runs
    tv = exact.total_variation(log_p, hist)
    assert tv < tol, (alpha, tv, tol)
