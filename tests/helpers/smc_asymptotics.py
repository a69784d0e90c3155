"""The large-N law of Power-SMC's estimates on a tabular problem, by enumeration: the test oracle
for statistical tolerances (derived from the nominal N and the known law, never from the sampler's
own output).

On a tabular problem (``tests/tabular_problems.Problem``) a particle's path is
x = (A_0, s_1, A_1, s_2, ..., A_{P-1}, s_P) from the fixed s_0; all (C S)^P paths are enumerated in
float64 numpy. Chunk m is proposed from q_{1/a_m}(. | s_m) T(. | s_m, A_m) (top-k truncated like
psmc), and after chunk m the population targets the stage law (docs/method.md "Schedule", paper.md A.2, A.6)

    pi_m(x_{0:m})  ∝  prod_{j <= m} q(A_j | s_j)^{a_{m+1}} T(s_{j+1} | s_j, A_j)^{e_{m+1}}

with a_P = alpha and e = 1 (target "policy") or e = a (target "full"); pi_{P-1} is the target.
Resampling splits the chunks into epochs (tau_{e-1}, tau_e]. For multinomial resampling at a fixed
schedule the estimates are asymptotically normal (Chopin 2004, Theorem 1; Del Moral 2004, ch. 9;
Doucet & Johansen 2009, section 3.5): with

    r_e(x_{0:tau_e}) = pi(x_{0:tau_e})^2 / (pi_{tau_{e-1}}(x_{0:tau_{e-1}}) Q_e(x_{tau_{e-1}+1:tau_e} | x_{0:tau_{e-1}}))

(pi(x_{0:t}) the target's marginal of the first t+1 chunks and states, Q_e the proposal over the
epoch's chunks, pi_{-1} = 1) and g_k(x_{0:t}) = pi(plan = k | x_{0:t}) - p_k,

    N Var(p_hat_k)  ->  sigma_k^2 = sum_e sum_x r_e(x) g_k(x)^2                  (weighted histogram)
    N Var(Z_hat/Z)  ->  sigma_Z^2 = sum_e (sum_x r_e(x) - 1)                      (evidence, unbiased)
    N E[p_hat_k - p_k] -> b_k     = - sum_e sum_x r_e(x) g_k(x)                   (O(1/N) bias)

The bias is the delta method on p_hat = gamma_hat(1_k) / gamma_hat(1), whose numerator and
denominator are unbiased with asymptotic covariance sum_e [sum_x r_e E[f|x] E[g|x] - pi(f) pi(g)].
Resampling after the last chunk adds an empty epoch (r = pi, g = 1{plan = k} - p_k: Var_pi(1_k)).
Stratified resampling never has a larger conditional variance than multinomial (Douc, Cappe &
Moulines 2005); systematic is lower in practice, so the multinomial sigma_k is a conservative
yardstick for all three schemes (``test_asymptotic_law_predicts_the_sampler`` checks the formula
against runs of psmc). The limiting ESS / N after chunk m in epoch e is 1 / sum_x pi_m^2 / (pi_prev Q),
which fixes the limiting resampling schedule of ESS-triggered resampling (Del Moral, Doucet & Jasra
2012): ``limiting_schedules`` returns it, branching where the limit is too close to kappa to call.
"""
from __future__ import annotations

import itertools
from typing import NamedTuple, Sequence

import numpy as np

from psmc import exact


class Asymptotics(NamedTuple):
    """Large-N law of one configuration on one resampling schedule (K = C**P plans)."""

    log_target: np.ndarray   # float[K] log p_k of the target plan law
    log_z: float             # log Z of the target
    sigma: np.ndarray        # float[K] sigma_k: sd of p_hat_k is sigma_k / sqrt(N)
    bias: np.ndarray         # float[K] b_k: E[p_hat_k] - p_k = b_k / N + O(N^-2)
    sigma_z: float           # sd of Z_hat / Z is sigma_z / sqrt(N)
    ess_fraction: np.ndarray  # float[P] limiting ESS / N after each chunk (before resampling)
    schedule: tuple          # bool[P]: resampling after chunk m


def exponents(alpha: float, horizon: int, ramp_chunks) -> np.ndarray:
    """float[P + 1] a_0..a_{P-1}, a_P = alpha: psmc.schedule.chunk_exponents re-derived in numpy (A.6).

    ``ramp_chunks`` may also be the sequence itself (float[P + 1], e.g. ``adaptive_exponents``)."""
    if np.ndim(ramp_chunks) == 1:
        a = np.asarray(ramp_chunks, dtype=np.float64)
        if a.shape != (horizon + 1,) or a[horizon] != alpha:
            raise ValueError(f"an exponent sequence must be float[P + 1] ending at alpha, got {a}")
        return a
    m = np.arange(horizon + 1)
    a = np.full(horizon + 1, float(alpha)) if ramp_chunks == 0 else 1.0 + (alpha - 1.0) * np.minimum(m + 1, ramp_chunks) / ramp_chunks
    a[horizon] = alpha
    return a


class _Paths:
    """Every path of a problem over P chunks, with per-chunk log terms as float[P, L] (L = (C S)^P)."""

    def __init__(self, problem, horizon: int, top_k: int | None):
        z, t = problem.logits, problem.transition
        s_num, c_num = t.shape[0], t.shape[1]
        self.horizon, self.width = horizon, c_num * s_num
        digits = np.indices((c_num, s_num) * horizon).reshape(2 * horizon, -1)
        chunks, nxt = digits[0::2], digits[1::2]  # int[P, L]: A_m and s_{m+1}
        states = np.vstack([np.zeros((1, chunks.shape[1]), int), nxt[:-1]])  # s_m
        self.chunks, self.states = chunks, states
        self.plan = np.sum(chunks * (c_num ** np.arange(horizon - 1, -1, -1))[:, None], axis=0)
        self.num_plans = c_num ** horizon
        base = exact.chunk_log_pmf(z, 1.0, None)
        support = exact.chunk_log_pmf(z, 1.0, top_k) > -np.inf
        self.log_q = np.where(support, base, -np.inf)[states, chunks]   # -inf off the top-k support
        with np.errstate(divide="ignore"):
            self.log_t = np.log(t)[states, chunks, nxt]
        self.z, self.top_k = z, top_k

    def log_proposal(self, a: float, m: int) -> np.ndarray:
        return exact.chunk_log_pmf(self.z, 1.0 / a, self.top_k)[self.states[m], self.chunks[m]] + self.log_t[m]

    def prefix(self, values: np.ndarray, m: int) -> np.ndarray:
        """float[L] per path -> float[(C S)^(m+1)]: a function of the first m + 1 chunks, one value per prefix."""
        if m < 0:
            return values[:1] * 0.0
        return values.reshape(self.width ** (m + 1), -1)[:, 0]

    def marginal(self, prob: np.ndarray, m: int) -> np.ndarray:
        if m < 0:
            return np.array([prob.sum()])
        return prob.reshape(self.width ** (m + 1), -1).sum(axis=1)


def _normalise(log_w: np.ndarray) -> np.ndarray:
    return log_w - exact._logsumexp(log_w)


def _stage_log(paths: _Paths, a: np.ndarray, target: str, m: int) -> np.ndarray:
    """float[L] log of the unnormalised stage law after chunk m (exponent a_{m+1}), per full path."""
    e = a[m + 1]
    rollout = e if target == "full" else 1.0
    with np.errstate(invalid="ignore"):
        terms = e * paths.log_q[: m + 1] + rollout * paths.log_t[: m + 1]
    return np.sum(terms, axis=0)


def asymptotics(problem, horizon: int, alpha: float, ramp_chunks, schedule: Sequence[bool],
                target: str = "policy", top_k: int | None = None) -> Asymptotics:
    """The large-N law (module doc) of power_smc on ``problem`` with multinomial resampling after the
    chunks flagged in ``schedule`` (bool[P])."""
    schedule = tuple(bool(s) for s in schedule)
    if len(schedule) != horizon:
        raise ValueError(f"schedule must have one flag per chunk ({horizon}), got {len(schedule)}")
    paths = _Paths(problem, horizon, top_k)
    a = exponents(alpha, horizon, ramp_chunks)
    log_final = _stage_log(paths, a, target, horizon - 1)
    log_z = float(exact._logsumexp(log_final))
    pi = np.exp(log_final - log_z)                       # float[L] target over full paths
    p = np.bincount(paths.plan, weights=pi, minlength=paths.num_plans)
    stage = [_normalise(paths.prefix(_stage_log(paths, a, target, m), m)) for m in range(horizon)]  # log pi_m on prefixes
    log_prop = [paths.log_proposal(a[m], m) for m in range(horizon)]

    def epoch_terms(prev: int, end: int):
        """(log r_e per prefix of length end + 1, g_k per prefix float[prefixes, K]) of epoch (prev, end]."""
        log_prev = np.zeros(1) if prev < 0 else stage[prev]
        log_q_epoch = np.sum(log_prop[prev + 1: end + 1], axis=0) if end > prev else np.zeros_like(pi)
        n_prefix = paths.width ** (end + 1)
        reps = n_prefix // log_prev.size
        with np.errstate(divide="ignore"):
            log_marg = np.log(paths.marginal(pi, end))
        with np.errstate(invalid="ignore"):
            log_r = 2 * log_marg - np.repeat(log_prev, reps) - paths.prefix(log_q_epoch, end)
        log_r = np.where(np.isfinite(log_marg), log_r, -np.inf)
        prefix_of = np.arange(pi.size) // (pi.size // n_prefix)
        joint = np.zeros((n_prefix, paths.num_plans))
        np.add.at(joint, (prefix_of, paths.plan), pi)
        marg = np.exp(log_marg)
        with np.errstate(invalid="ignore", divide="ignore"):
            cond = np.where(marg[:, None] > 0, joint / marg[:, None], 0.0)
        return log_r, cond - p[None, :]

    def ess_fraction(prev: int, m: int) -> float:
        log_prev = np.zeros(1) if prev < 0 else stage[prev]
        reps = paths.width ** (m + 1) // log_prev.size
        with np.errstate(invalid="ignore"):
            log_w = stage[m] - np.repeat(log_prev, reps) - paths.prefix(np.sum(log_prop[prev + 1: m + 1], axis=0), m)
        log_w = np.where(np.isfinite(stage[m]), log_w, -np.inf)
        return float(np.exp(-exact._logsumexp(stage[m] + log_w)))  # 1 / E[w^2], E over pi_prev Q

    sigma2 = np.zeros(paths.num_plans)
    bias = np.zeros(paths.num_plans)
    z_var = 0.0
    ess = np.zeros(horizon)
    prev = -1
    boundaries = [m for m in range(horizon) if schedule[m]]
    for m in range(horizon):
        ess[m] = ess_fraction(prev, m)
        if schedule[m]:
            prev = m
    prev = -1
    epochs = []
    for tau in boundaries:
        epochs.append((prev, tau))
        prev = tau
    epochs.append((prev, horizon - 1))  # the last epoch (empty when resampled after the last chunk)
    for prev, end in epochs:
        log_r, g = epoch_terms(prev, end)
        r = np.exp(log_r)
        sigma2 += r @ (g ** 2)
        bias -= r @ g
        z_var += float(r.sum()) - 1.0
    with np.errstate(divide="ignore"):
        log_p = np.log(p)
    return Asymptotics(log_p, log_z, np.sqrt(sigma2), bias, float(np.sqrt(max(z_var, 0.0))), ess, schedule)


def limiting_schedules(problem, horizon: int, alpha: float, ramp_chunks, resample_every: int, kappa: float,
                       target: str = "policy", top_k: int | None = None, margin: float = 0.01) -> list[tuple]:
    """The resampling schedules ESS-triggered resampling follows as N -> infinity (bool[P] each).

    At a check the limit ESS / N is compared with kappa; where it lies within ``margin`` of kappa
    both decisions are kept (finite-N runs may go either way), so more than one schedule may return.
    """
    out = []

    def grow(prefix: tuple):
        m = len(prefix)
        if m == horizon:
            out.append(prefix)
            return
        check = (m + 1) % resample_every == 0
        if not check:
            grow(prefix + (False,))
            return
        padded = prefix + (False,) * (horizon - m)
        frac = asymptotics(problem, horizon, alpha, ramp_chunks, padded, target, top_k).ess_fraction[m]
        if frac < kappa + margin:
            grow(prefix + (True,))
        if frac >= kappa - margin:
            grow(prefix + (False,))

    grow(())
    return out


def adaptive_exponents(problem, horizon: int, alpha: float, fraction: float, target: str = "policy",
                       top_k: int | None = None, steps: int = 24) -> np.ndarray:
    """float[P + 1]: the limit as N -> infinity of the exponents ``schedule="adaptive"`` chooses.

    After chunk m the weighted particles approximate the law pi~_m(x_{0:m}) of the prefix at the
    exponent a_m it was proposed with, ∝ prod_{j <= m} q(A_j | s_j)^{a_m} T_j^{e}, whatever the
    resampling did; with L = sum_{j <= m} log q (+ log T for "full") the conditional ESS of the
    reweighting (a - a_m) L tends to N (E[e^{dL}])^2 / E[e^{2dL}] under pi~_m, and a_{m+1} is the
    same bisection as psmc.schedule.adaptive_next_exponent on it (float64). a_0 = 1, a_P = alpha.
    """
    paths = _Paths(problem, horizon, top_k)
    a = np.empty(horizon + 1)
    a[0], a[horizon] = 1.0, alpha
    for m in range(horizon - 1):
        rollout = a[m] if target == "full" else 1.0
        with np.errstate(invalid="ignore"):
            log_stage = np.sum(a[m] * paths.log_q[: m + 1] + rollout * paths.log_t[: m + 1], axis=0)
            score = np.sum(paths.log_q[: m + 1] + (paths.log_t[: m + 1] if target == "full" else 0.0), axis=0)
        log_w = _normalise(paths.prefix(log_stage, m))  # pi~_m on prefixes (each prefix once)
        score = np.where(np.isfinite(log_w), paths.prefix(score, m), 0.0)

        def feasible(x):
            d = x - a[m]
            return np.exp(2 * exact._logsumexp(log_w + d * score) - exact._logsumexp(log_w + 2 * d * score)) >= fraction

        low, high = a[m], alpha
        for _ in range(steps):
            mid = 0.5 * (low + high)
            low, high = (mid, high) if feasible(mid) else (low, mid)
        a[m + 1] = alpha if feasible(alpha) else low
    return a


def tv_tolerance(laws: Sequence[Asymptotics], num_particles: int, runs: int, sigmas: float = 3.0) -> float:
    """TV tolerance of the run-pooled weighted histogram of ``runs`` independent runs of N particles.

    Per plan |p_hat_k - p_k| <= |b_k| / N + sigmas * sigma_k / sqrt(N runs). The sum of |deviations|
    has mean sqrt(2/pi) sum sd_k and sd at most sqrt(1 - 2/pi) sum sd_k (perfect correlation), so
    3 sum sd_k lies >= 3.6 of those sd above its mean whatever the correlation. With several
    possible schedules the worst is taken plan by plan.
    """
    sd = np.max([law.sigma for law in laws], axis=0) / np.sqrt(num_particles * runs)
    bias = np.max([np.abs(law.bias) for law in laws], axis=0) / num_particles
    return float(0.5 * np.sum(bias + sigmas * sd))


def evidence_tolerance(laws: Sequence[Asymptotics], num_particles: int, runs: int, sigmas: float = 4.0,
                       rounding: float = 1e-5) -> float:
    """|mean_r Z_hat_r / Z - 1| tolerance: Z_hat is unbiased, its run mean has sd sigma_Z / sqrt(N runs);
    ``rounding`` covers float32 log-evidence sums (a few ulp of |log Z| <= 10 per chunk), which
    matter only where sigma_Z = 0 (constant weights)."""
    return float(sigmas * max(law.sigma_z for law in laws) / np.sqrt(num_particles * runs) + rounding)


def all_schedules(horizon: int, resample_every: int) -> list[tuple]:
    """Every schedule that resamples only at checks (for bounds that hold whatever ESS decides)."""
    checks = [m for m in range(horizon) if (m + 1) % resample_every == 0]
    out = []
    for flags in itertools.product((False, True), repeat=len(checks)):
        s = [False] * horizon
        for m, f in zip(checks, flags):
            s[m] = f
        out.append(tuple(s))
    return out
