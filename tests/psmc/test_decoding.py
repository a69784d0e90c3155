"""Plain (low-)temperature decoding (psmc.sample_chunk), the baselines: the law of its tokens is
softmax(z / T) slot by slot, greedy (T = 0) is the argmax with ties to the lower bin, top-k keeps
the k largest logits."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from policies.tabular import TabularPolicy
from psmc import exact
from tests.helpers.tabular_problems import histogram_tolerance

LOGITS = np.array([[[1.5, -0.5, 0.0, 0.7]], [[0.0, 2.0, 2.0, -1.0]]], np.float32)  # [S=2, J=1, B=4]
POLICY = TabularPolicy(jnp.asarray(LOGITS))


def draws(temperature, state=0, top_k=None, n=40_000, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    fn = jax.jit(jax.vmap(lambda k: psmc.sample_chunk(k, POLICY, jnp.int32(state), temperature, top_k)))
    return np.asarray(fn(keys))[:, 0]


@pytest.mark.parametrize("temperature,top_k", [(1.0, None), (0.4, None), (0.6, 2)])
def test_tokens_follow_the_tempered_pmf(temperature, top_k):
    log_q = exact.chunk_log_pmf(LOGITS, temperature, top_k)[0]
    freq = np.bincount(draws(temperature, top_k=top_k), minlength=4) / 40_000
    tol = histogram_tolerance(log_q, 40_000)  # independent draws: exact multinomial noise
    for t in {1.0, 0.4, 0.6} - {temperature}:  # the test tells the temperature from the others
        assert exact.total_variation(log_q, exact.chunk_log_pmf(LOGITS, t, top_k)[0], q_is_log=True) > 2 * tol
    assert exact.total_variation(log_q, freq) < tol
    if top_k is not None:
        assert set(np.unique(draws(temperature, top_k=top_k, n=2000))) <= {0, 3}


def test_greedy_is_the_argmax_with_ties_to_the_lower_bin():
    for key in range(3):
        assert int(draws(0.0, state=0, n=1, seed=key)[0]) == 0
        assert int(draws(0.0, state=1, n=1, seed=key)[0]) == 1  # bins 1 and 2 tie: the lower one
        assert int(draws(0.0, state=1, top_k=1, n=1, seed=key)[0]) == 1
    rng = np.random.default_rng(1)
    table = rng.normal(size=(16, 6, 9)).astype(np.float32)
    policy = TabularPolicy(jnp.asarray(table))
    greedy = jax.jit(jax.vmap(lambda s: psmc.sample_chunk(jax.random.PRNGKey(0), policy, s, 0.0)))(jnp.arange(16))
    np.testing.assert_array_equal(np.asarray(greedy), np.argmax(table, axis=-1))


def test_a_concrete_negative_or_infinite_temperature_is_refused_by_name():
    """T < 0 used to decode greedily without a word (T <= 0 takes the argmax branch); a traced T is
    not checked (it varies without recompiling), so the jitted call still runs."""
    key = jax.random.PRNGKey(0)
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="temperature"):
            psmc.sample_chunk(key, POLICY, jnp.int32(0), bad)
    traced = jax.jit(lambda t: psmc.sample_chunk(key, POLICY, jnp.int32(0), t))(jnp.float32(0.5))
    assert traced.shape == (1,)
