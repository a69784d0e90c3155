"""Exact enumeration for small discrete problems: the oracle of the tests and notebooks.

A tabular problem has S states, a policy table of logits float[S, J, B] (the observation at a
boundary is the state itself), and a chunk transition table float[S, C, S] of probabilities
T(s' | s, c), where C = B**J chunks are indexed in mixed radix (slot 0 most significant, see
``chunk_index``). Everything is computed in float64 numpy, independently of the JAX sampler
(top-k is re-implemented here with the same tie rule: among equal logits the lower bin wins).

Targets over plans (A_0, ..., A_{P-1}) from s_0, marginalising the rollout (paper.md 3.1, A.2):

    policy-only:  p~(plan) ∝ sum_{s_1..s_P} prod_m q(A_m | s_m)^alpha T(s_{m+1} | s_m, A_m)
    full:         p(plan)  ∝ sum_{s_1..s_P} prod_m q(A_m | s_m)^alpha T(s_{m+1} | s_m, A_m)^alpha

with q restricted to the top-k support when top_k is given. The normaliser Z is the sum of the
unnormalised masses; ``exp(SMCOutput.log_evidence)`` is an unbiased estimator of it.
"""
from __future__ import annotations

import itertools

import numpy as np

TARGETS = ("policy", "full")


def _logsumexp(x: np.ndarray, axis=None) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    peak = np.max(x, axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(x - peak), axis=axis, keepdims=True)) + peak
    return np.squeeze(out, axis=axis) if axis is not None else out.reshape(())


def _log_softmax(z: np.ndarray) -> np.ndarray:
    return z - _logsumexp(z, axis=-1)[..., None]


def _top_k_mask(logits: np.ndarray, top_k: int | None) -> np.ndarray:
    """bool[..., B]: the top_k bins of each slot (ties: lower bin index first)."""
    if top_k is None or top_k >= logits.shape[-1]:
        return np.ones(logits.shape, dtype=bool)
    order = np.argsort(-logits, axis=-1, kind="stable")[..., :top_k]
    mask = np.zeros(logits.shape, dtype=bool)
    np.put_along_axis(mask, order, True, axis=-1)
    return mask


def all_chunks(num_slots: int, num_bins: int) -> np.ndarray:
    """int[C, J]: every chunk, row c being the tokens of chunk index c (mixed radix, slot 0 first)."""
    return np.array(list(itertools.product(range(num_bins), repeat=num_slots)), dtype=np.int64)


def chunk_index(tokens: np.ndarray, num_bins: int) -> np.ndarray:
    """int[...]: mixed-radix index of chunks int[..., J] (slot 0 most significant)."""
    tokens = np.asarray(tokens, dtype=np.int64)
    weights = num_bins ** np.arange(tokens.shape[-1] - 1, -1, -1)
    return np.sum(tokens * weights, axis=-1)


def plan_index(plans: np.ndarray, num_bins: int) -> np.ndarray:
    """int[...]: index into the C**P plan space of plans int[..., P, J] (chunk 0 most significant)."""
    c = chunk_index(plans, num_bins)  # [..., P]
    num_chunks = num_bins ** np.asarray(plans).shape[-1]
    weights = num_chunks ** np.arange(c.shape[-1] - 1, -1, -1)
    return np.sum(c * weights, axis=-1)


def chunk_log_pmf(policy_logits: np.ndarray, temperature: float = 1.0, top_k: int | None = None) -> np.ndarray:
    """float[S, C]: log q_T(c | s) = sum_j log softmax(truncate(z_j) / T)(c_j) (A.3)."""
    z = np.asarray(policy_logits, dtype=np.float64)
    masked = np.where(_top_k_mask(z, top_k), z, -np.inf)
    slot_logp = _log_softmax(masked / temperature)  # [S, J, B]
    chunks = all_chunks(z.shape[1], z.shape[2])  # [C, J]
    j = np.arange(z.shape[1])
    return np.sum(slot_logp[:, j[None, :], chunks], axis=-1)  # [S, C]


def chunk_log_weight(policy_logits: np.ndarray, alpha: float, top_k: int | None = None) -> np.ndarray:
    """float[S, C]: alpha * log q(c | s) on the top-k support, -inf off it (the target's policy factor)."""
    z = np.asarray(policy_logits, dtype=np.float64)
    base = chunk_log_pmf(z, 1.0, None)
    support = chunk_log_pmf(z, 1.0, top_k) > -np.inf
    return np.where(support, alpha * base, -np.inf)


def _transition_log(transition: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(transition, dtype=np.float64))


def _check_target(target: str) -> None:
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")


def _plan_forward(log_w: np.ndarray, log_t: np.ndarray, s0: int, horizon: int) -> np.ndarray:
    """float[C**P]: log sum over state paths of prod_m exp(log_w[s_m, A_m] + log_t[s_m, A_m, s_{m+1}])."""
    num_states, num_chunks = log_w.shape
    f = np.full((1, num_states), -np.inf)
    f[0, s0] = 0.0
    for _ in range(horizon):
        # f[prefix, s] -> g[prefix, c, s'] = logsumexp_s f[prefix, s] + log_w[s, c] + log_t[s, c, s']
        g = f[:, :, None, None] + log_w[None, :, :, None] + log_t[None, :, :, :]
        f = _logsumexp(g, axis=1).reshape(-1, num_states)
    return _logsumexp(f, axis=1)


def power_target(policy_logits, transition, s0: int, horizon: int, alpha: float,
                 target: str = "policy", top_k: int | None = None) -> tuple[np.ndarray, float]:
    """(float[C**P] log probabilities of plans, log Z) of the policy-only or full power target."""
    _check_target(target)
    log_w = chunk_log_weight(policy_logits, alpha, top_k)
    log_t = _transition_log(transition) * (alpha if target == "full" else 1.0)
    log_mass = _plan_forward(log_w, log_t, s0, horizon)
    log_z = float(_logsumexp(log_mass))
    return log_mass - log_z, log_z


def decoding_plan_distribution(policy_logits, transition, s0: int, horizon: int,
                               temperature: float = 1.0, top_k: int | None = None) -> np.ndarray:
    """float[C**P]: log probabilities of the plans of closed-loop temperature-T chunk decoding.

    Each boundary samples a chunk from q_T(. | s_m) and the world moves on: the plan law of the
    baselines (base decoding at T = 1, low-temperature decoding at T < 1), with no future correction.
    """
    log_w = chunk_log_pmf(policy_logits, temperature, top_k)
    return _plan_forward(log_w, _transition_log(transition), s0, horizon)


def log_future_values(policy_logits, transition, horizon: int, alpha: float,
                      target: str = "policy", top_k: int | None = None) -> np.ndarray:
    """float[P + 1, S]: log V_m(s), the powered mass of all continuations from boundary m (A.1).

    V_P = 1; V_m(s) = sum_c q(c | s)^alpha sum_{s'} T(s' | s, c)^e V_{m+1}(s'), e = 1 ("policy")
    or alpha ("full").
    """
    _check_target(target)
    log_w = chunk_log_weight(policy_logits, alpha, top_k)
    log_t = _transition_log(transition) * (alpha if target == "full" else 1.0)
    values = np.zeros((horizon + 1, log_w.shape[0]))
    for m in range(horizon - 1, -1, -1):
        values[m] = _logsumexp(log_w[:, :, None] + log_t + values[m + 1][None, None, :], axis=(1, 2))
    return values


def log_future_correction(policy_logits, transition, chunks_left: int, alpha: float,
                          target: str = "policy", top_k: int | None = None) -> np.ndarray:
    """float[S, C]: log Gamma(s, c) = log sum_{s'} T(s' | s, c)^e V(s') with chunks_left - 1 chunks after (A.1)."""
    values = log_future_values(policy_logits, transition, chunks_left, alpha, target, top_k)
    log_t = _transition_log(transition) * (alpha if target == "full" else 1.0)
    return _logsumexp(log_t + values[1][None, None, :], axis=2)


def next_chunk_conditional(policy_logits, transition, state: int, chunks_left: int, alpha: float,
                           target: str = "policy", top_k: int | None = None) -> np.ndarray:
    """float[C]: log Pi(A | s) ∝ alpha log q(A | s) + log Gamma(s, A), the exact next-chunk law (A.1).

    Low-temperature decoding at T = 1 / alpha keeps only the first term.
    """
    log_w = chunk_log_weight(policy_logits, alpha, top_k)[state]
    unnorm = log_w + log_future_correction(policy_logits, transition, chunks_left, alpha, target, top_k)[state]
    return unnorm - _logsumexp(unnorm)


def total_variation(log_p: np.ndarray, q: np.ndarray, q_is_log: bool = False) -> float:
    """0.5 * sum |p - q| for a log pmf ``log_p`` and a pmf (or log pmf) ``q`` over the same outcomes."""
    p = np.exp(np.asarray(log_p, dtype=np.float64))
    q = np.exp(np.asarray(q, dtype=np.float64)) if q_is_log else np.asarray(q, dtype=np.float64)
    return 0.5 * float(np.sum(np.abs(p - q)))


def weighted_plan_histogram(plans: np.ndarray, log_weights: np.ndarray, num_bins: int) -> np.ndarray:
    """float[C**P]: sum over runs of normalised weights of plans int[R, N, P, J], averaged over runs.

    This is the law of ``select_plan`` given the runs (its Rao-Blackwellisation).
    """
    plans = np.asarray(plans)
    num_runs, _, horizon, num_slots = plans.shape
    size = (num_bins ** num_slots) ** horizon
    idx = plan_index(plans, num_bins).reshape(-1)
    w = np.exp(np.asarray(log_weights, dtype=np.float64)).reshape(-1)
    return np.bincount(idx, weights=w, minlength=size) / num_runs
