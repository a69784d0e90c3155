"""The ManiSkill base policy's training pieces (policies.maniskill_policy), without the simulator:
the folded standardisation with fine features, the action bounds, config validation, and a small
deterministic fit that reproduces its labels. The closed-loop strength of the real policy is a
benchmark result (docs/maniskill.md), not a unit test."""
from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policies import mlp
from policies.bc import action_bounds, fold_standardisation
from policies.maniskill_policy import FINE_INDEX, ManiSkillTrainConfig, train

D = 42


def _data(num=48, K=2, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(0.0, 1.0, (num, D)).astype(np.float32) * np.linspace(0.01, 2.0, D, dtype=np.float32)
    obs[:, list(FINE_INDEX)] *= 0.03  # mm- to cm-scale relative positions, as in PickCube
    # labels depend on coarse features and on the fine (mm-scale) relative positions
    drive = obs[:, :4] * 0.5 + obs[:, list(FINE_INDEX[:4])] / 0.03
    chunks = np.tanh(drive[:, None, :] + np.arange(K)[None, :, None] * 0.1).astype(np.float32)
    return obs, chunks


def test_fold_standardisation_with_fine_rows_equals_the_standardised_network():
    cfg = mlp.MLPConfig(obs_dim=D, fine_index=FINE_INDEX, hidden=16, slot_embed=4, chunk_len=2, action_dim=4,
                        num_bins=8)
    params = mlp.init(jax.random.PRNGKey(0), cfg)
    obs, _ = _data()
    mean, std = obs.mean(0), obs.std(0) + 0.1
    folded = fold_standardisation(params, jnp.asarray(mean), jnp.asarray(std))
    fine = jnp.asarray(FINE_INDEX, jnp.int32)
    for x in obs[:4]:
        want = mlp.apply(params, jnp.concatenate([(x - mean) / std, jnp.tanh(x[list(FINE_INDEX)] / mlp.FINE_SCALE)]))
        got = mlp.apply(folded, jnp.asarray(x), fine)
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-4)


def test_action_bounds_minmax_keeps_every_action_and_q01q99_clips_the_tails():
    chunks = np.zeros((1000, 2, 4), np.float32)
    chunks[:, :, 0] = np.linspace(-0.2, 0.2, 1000)[:, None]
    chunks[0, 0, 0], chunks[1, 0, 0] = -1.0, 1.0  # the expert's rare large corrections
    low, high = action_bounds(chunks, "minmax")
    assert low[0] == -1.0 and high[0] == 1.0
    qlow, qhigh = action_bounds(chunks, "q01q99")
    assert -0.25 < qlow[0] < -0.15 and 0.15 < qhigh[0] < 0.25
    assert high[1] - low[1] == 1.0  # a constant dimension still gets a range


def test_config_validation_names_the_argument():
    with pytest.raises(ValueError, match="bounds"):
        ManiSkillTrainConfig(bounds="q05q95").validate()
    with pytest.raises(ValueError, match="fine_features"):
        ManiSkillTrainConfig(fine_features=1).validate()
    with pytest.raises(ValueError, match="hidden"):
        ManiSkillTrainConfig(hidden=0).validate()
    with pytest.raises(ValueError, match="dagger_rounds"):
        ManiSkillTrainConfig(dagger_rounds=-1).validate()
    with pytest.raises(ValueError, match="dagger_temperature"):
        ManiSkillTrainConfig(dagger_temperature=float("nan")).validate()


@pytest.mark.parametrize("fine_features", [True, False])
def test_small_fit_is_deterministic_and_reproduces_its_labels(fine_features):
    """48 examples, 600 AdamW steps: greedy decoding of the trained head gives back the training
    chunks within two bin widths (of 32 bins over the minmax range) for at least 90% of the entries;
    a second run with the same seed gives the same weights bit for bit."""
    obs, chunks = _data(K=2)
    cfg = ManiSkillTrainConfig(chunk_len=2, steps=600, batch_size=48, hidden=64, slot_embed=16, num_bins=32,
                               learning_rate=3e-3, fine_features=fine_features)
    policy, info = train(cfg, obs, chunks)
    again, _ = train(cfg, obs, chunks)
    for a, b in zip(jax.tree.leaves(policy), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert policy.fine_index.shape == ((len(FINE_INDEX),) if fine_features else (0,))
    tokens = jax.vmap(lambda x: jnp.argmax(policy.logits(x), -1))(jnp.asarray(obs))
    decoded = np.asarray(jax.vmap(policy.decode)(tokens))
    width = (np.asarray(policy.action_high) - np.asarray(policy.action_low)) / cfg.num_bins
    close = np.abs(decoded - chunks) <= 2 * width
    assert close.mean() >= 0.9, close.mean()
    assert info["final_loss"] < info["initial_loss"]
    np.testing.assert_allclose(info["action_low"], chunks.reshape(-1, 4).min(0), rtol=1e-6)



def test_returned_policy_on_raw_observations_has_the_fitted_networks_loss():
    """The folded policy on RAW observations gives the same cross-entropy on the first examples as
    the fitted network on its training inputs (``probe_loss``): the inference pipeline (fold + fine
    features rebuilt from raw x) is the training one. A train-time feature that inference does not
    rebuild the same way (e.g. fine features without the tanh) shows up as a different loss."""
    obs, chunks = _data(K=2)
    cfg = ManiSkillTrainConfig(chunk_len=2, steps=200, batch_size=48, hidden=32, slot_embed=8, num_bins=16,
                               learning_rate=3e-3)
    policy, info = train(cfg, obs, chunks)
    logits = jax.vmap(policy.logits)(jnp.asarray(obs))
    tokens = policy.encode(jnp.asarray(chunks))
    logp = jax.nn.log_softmax(logits, -1)
    loss = float(-jnp.take_along_axis(logp, tokens[..., None], -1)[..., 0].sum(-1).mean())
    np.testing.assert_allclose(loss, info["probe_loss"], rtol=1e-4)


def test_plan_label_examples_keep_exactly_the_windows_without_a_kick():
    """chunk_examples with ``kicked``: an example at step t is kept iff no kick happened at steps
    t .. t+K-2 (its K labels are then the expert's own plan from obs_t; a kick at t+K-1 only moves the
    state after the chunk). Checked against a direct enumeration on a random kick pattern."""
    from policies.maniskill_expert import chunk_examples

    rng = np.random.default_rng(3)
    E, T, K = 3, 40, 4
    obs = np.arange(E * T, dtype=np.float32).reshape(E, T, 1)        # obs = global step id
    act = np.repeat(obs, 4, axis=2) + np.arange(4, dtype=np.float32)  # action k of step id: id + k
    kicked = rng.random((E, T)) < 0.15
    x, chunks = chunk_examples(obs, act, K, kicked)
    want = [e * T + t for e in range(E) for t in range(T - K + 1) if not kicked[e, t:t + K - 1].any()]
    np.testing.assert_array_equal(x[:, 0], want)
    np.testing.assert_array_equal(chunks[:, :, 0], np.asarray(want)[:, None] + np.arange(K))
    x_all, _ = chunk_examples(obs, act, K)
    assert x_all.shape[0] == E * (T - K + 1) > x.shape[0]
