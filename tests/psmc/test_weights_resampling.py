"""Log-weight utilities and the three resampling schemes, edge cases and statistics."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from psmc.resampling import RESAMPLERS
from psmc.weights import all_invalid, log_mean_exp, logsumexp, normalize

KEYS = jax.random.split(jax.random.PRNGKey(0), 20000)


def offspring_counts(scheme, log_w, num, keys=KEYS):
    idx = jax.vmap(lambda k: RESAMPLERS[scheme](k, log_w, num))(keys)
    return np.asarray(jax.vmap(lambda i: jnp.bincount(i, length=log_w.shape[0]))(idx))


def test_ess_and_normalisation():
    lw = jnp.log(jnp.array([1.0, 1.0, 2.0]))
    np.testing.assert_allclose(psmc.ess(lw), 16.0 / 6.0, rtol=1e-6)
    np.testing.assert_allclose(psmc.ess(jnp.zeros(7)), 7.0, rtol=1e-6)
    np.testing.assert_allclose(psmc.ess(jnp.array([0.0, -jnp.inf, jnp.nan])), 1.0, rtol=1e-6)
    assert float(psmc.ess(jnp.full(4, -jnp.inf))) == 0.0
    # float32: eps * |123| ~ 1e-5 of rounding in the shift.
    np.testing.assert_allclose(logsumexp(normalize(lw + 123.0)), 0.0, atol=2e-5)
    np.testing.assert_allclose(normalize(jnp.full(4, jnp.nan)), np.full(4, -np.log(4)), rtol=1e-6)
    np.testing.assert_allclose(log_mean_exp(jnp.log(jnp.array([1.0, 3.0]))), np.log(2.0), rtol=1e-6)
    assert bool(all_invalid(jnp.array([jnp.nan, -jnp.inf])))
    assert not bool(all_invalid(jnp.array([jnp.nan, -3.0])))


def test_evidence_increment_telescopes_and_is_nan_free():
    old = jnp.zeros(4)
    new = jnp.log(jnp.array([1.0, 2.0, 3.0, 6.0]))
    np.testing.assert_allclose(psmc.log_evidence_increment(new, old), np.log(3.0), rtol=1e-6)
    dead = jnp.full(4, -jnp.inf)
    assert float(psmc.log_evidence_increment(dead, old)) == -np.inf
    assert float(psmc.log_evidence_increment(new, dead)) == -np.inf


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_zero_weights_at_either_end_never_selected(scheme):
    lw = jnp.array([-jnp.inf, -jnp.inf, 0.0, 1.0, 0.5, -jnp.inf, jnp.nan])
    counts = offspring_counts(scheme, lw, 16, KEYS[:2000])
    assert counts[:, [0, 1, 5, 6]].sum() == 0
    assert np.all(counts.sum(1) == 16)


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_float32_cumsum_below_total_never_picks_trailing_zero_weights(scheme):
    # 100000 equal float32 weights: the running sum drifts from the exact total; the trailing
    # -inf particles must still never be chosen, and indices stay in range.
    n = 100_000
    lw = jnp.concatenate([jnp.zeros(n - 3), jnp.full(3, -jnp.inf)])
    idx = jax.vmap(lambda k: RESAMPLERS[scheme](k, lw, n))(KEYS[:20])
    assert int(idx.max()) < n - 3 and int(idx.min()) >= 0
    assert idx.dtype == jnp.int32


def test_systematic_picks_last_positive_particle_when_u_is_near_one():
    # A single heavy last particle after many light ones: u close to 1 must map to it.
    lw = jnp.concatenate([jnp.full(999, -30.0), jnp.zeros(1), jnp.full(5, -jnp.inf)])
    idx = psmc.systematic_resample(jax.random.PRNGKey(3), lw, 1000)
    assert int(idx.max()) == 999


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_all_invalid_weights_resample_uniformly(scheme):
    lw = jnp.array([jnp.nan, -jnp.inf, jnp.nan, -jnp.inf])
    counts = offspring_counts(scheme, lw, 4, KEYS[:4000])
    # Uniform: each particle's mean offspring count is 1; 4000 runs give SE <= sqrt(1/4000) ~ 0.016.
    np.testing.assert_allclose(counts.mean(0), 1.0, atol=0.08)
    if scheme == "systematic":
        assert np.all(counts == 1)


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_offspring_counts_are_unbiased(scheme):
    w = np.array([0.05, 0.3, 0.0, 0.15, 0.4, 0.1])
    with np.errstate(divide="ignore"):
        lw = jnp.asarray(np.log(w) + 7.0, jnp.float32)
    num = 10
    counts = offspring_counts(scheme, lw, num)
    mean, se = counts.mean(0), counts.std(0) / np.sqrt(counts.shape[0]) + 1e-9
    # E[offspring_i] = num * W_i exactly; 4 standard errors over 20000 fixed keys.
    assert np.all(np.abs(mean - num * w) <= 4 * se + 1e-6), (mean, num * w)


def test_systematic_has_lower_variance_than_multinomial():
    lw = jnp.log(jnp.array([0.05, 0.3, 0.15, 0.4, 0.1]))
    var_sys = offspring_counts("systematic", lw, 10).var(0).sum()
    var_mult = offspring_counts("multinomial", lw, 10).var(0).sum()
    # Multinomial variance is sum_i n W_i (1 - W_i) = 7.3; systematic's is below 1 here.
    assert var_sys < 0.5 * var_mult


class Plans(NamedTuple):
    """The two fields of an SMCOutput that select_plan reads."""

    tokens: jax.Array
    log_weights: jax.Array


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_bad_arguments_are_refused_by_name_before_tracing(scheme):
    """num fixes the output's shape (an int >= 1) and the weights are float[N], N >= 1: anything else
    is a ValueError naming the argument (num = 0 used to return an empty array, a [2, 4] array was
    resampled as if flat, an empty one failed inside a reduction)."""
    key = jax.random.PRNGKey(0)
    for num in (0, -2, 2.5, True):
        with pytest.raises(ValueError, match="num must be"):
            RESAMPLERS[scheme](key, jnp.zeros(4), num)
    for shape in ((2, 4), (0,), ()):
        with pytest.raises(ValueError, match="log_weights must be float"):
            RESAMPLERS[scheme](key, jnp.zeros(shape), 4)
        with pytest.raises(ValueError, match="log_weights must be float"):
            psmc.ess(jnp.zeros(shape))
    assert RESAMPLERS[scheme](key, jnp.zeros(4), np.int64(3)).shape == (3,)  # a NumPy int is an int


def test_select_plan_refuses_what_is_not_one_planners_output():
    """select_plan names ``out`` for what is not an SMCOutput, and ``out.log_weights`` for a batch of outputs."""
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="out must be a psmc.SMCOutput"):
        psmc.select_plan(key, None)
    # a batch of two outputs (a vmapped planner's): its plan was silently rows of the batch axis, shape [2, 4, P, J]
    batch = Plans(tokens=jnp.arange(2 * 4 * 3).reshape(2, 4, 3, 1), log_weights=jnp.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"out.log_weights must be float\[N\] .* got shape \(2, 4\)"):
        psmc.select_plan(key, batch)
    assert jax.vmap(psmc.select_plan)(jax.random.split(key, 2), batch).shape == (2, 3, 1)
