"""Binned chunk policy, BC training, the .npz+JSON cache, and the policy in closed loop / psmc."""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from policies import bc, binned, cache, mlp
from policies import toy_policy as toy_bc
from policies.bc import TrainConfig
from worldmodels.toy import OBS_DIM, make_world

# A micro configuration for the determinism and cache checks (a few seconds, mostly compilation); the
# behaviour checks use the suite's trained toy policy (the default config, trained once per run).
TINY = TrainConfig(seed=0, num_episodes=32, steps=40, batch_size=32, hidden=32, slot_embed=8)


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("policies")
    policy = toy_bc.load_or_train_toy_policy(d, config=TINY)
    return d, policy


def test_tokens_actions_round_trip():
    low, high = jnp.array([-1.0, -0.5, -1.0]), jnp.array([1.0, 0.5, 1.0])
    tokens = jax.random.randint(jax.random.PRNGKey(0), (5, 24), 0, 256)
    actions = binned.tokens_to_actions(tokens, low, high, 256)
    assert actions.shape == (5, 8, 3)
    np.testing.assert_array_equal(binned.actions_to_tokens(actions, low, high, 256), tokens)
    a = jax.random.uniform(jax.random.PRNGKey(1), (5, 8, 3), minval=low, maxval=high)
    back = binned.tokens_to_actions(binned.actions_to_tokens(a, low, high, 256), low, high, 256)
    half_bin = (high - low) / 256 / 2
    assert np.all(np.abs(back - a) <= half_bin + 1e-6)
    # out-of-range actions clip to the end bins
    np.testing.assert_array_equal(binned.actions_to_tokens(jnp.full((1, 8, 3), 9.0), low, high, 256), 255)
    for bad in (0, -3):  # no bins: a ValueError naming the argument, not a ZeroDivisionError
        with pytest.raises(ValueError, match="num_bins"):
            binned.tokens_to_actions(tokens, low, high, bad)
        with pytest.raises(ValueError, match="num_bins"):
            binned.actions_to_tokens(actions, low, high, bad)


def test_tokens_and_actions_of_any_leading_rank_follow_the_slot_order_by_hand():
    """Slot j = k * d + i holds step k, dimension i; token b decodes to the bin centre
    -1 + (b + 1/2) 2 / B un-normalised per dimension. Checked against a NumPy loop over the slots
    for one chunk [K, d] / [J] and for a [2, 3] batch of chunks, with unequal bounds per dimension
    (a transposed slot order or a batch flattened to one axis gives other numbers or shapes)."""
    low, high = np.array([-1.0, -0.5, 0.0], np.float32), np.array([1.0, 0.5, 2.0], np.float32)
    rng = np.random.default_rng(3)
    tokens = rng.integers(0, 256, (2, 3, 24))
    decode = jax.jit(binned.tokens_to_actions, static_argnums=3)
    encode = jax.jit(binned.actions_to_tokens, static_argnums=3)
    expected = np.zeros((2, 3, 8, 3))
    for k in range(8):
        for i in range(3):
            centre = -1.0 + (tokens[..., k * 3 + i] + 0.5) * 2.0 / 256
            expected[..., k, i] = (centre + 1.0) / 2.0 * (high[i] - low[i]) + low[i]
    actions = np.asarray(decode(tokens, low, high, 256))
    assert actions.shape == (2, 3, 8, 3)
    np.testing.assert_allclose(actions, expected, atol=1e-6)
    one = np.asarray(decode(tokens[1, 2], low, high, 256))
    np.testing.assert_allclose(one, expected[1, 2], atol=1e-6)
    # encoding: the bin holding the normalised value, slot by slot, for a batch and for one chunk
    raw = rng.uniform(low - 0.2, high + 0.2, (2, 3, 8, 3)).astype(np.float32)
    by_hand = np.zeros((2, 3, 24), np.int64)
    for k in range(8):
        for i in range(3):
            v = np.clip(2.0 * (raw[..., k, i] - low[i]) / (high[i] - low[i]) - 1.0, -1.0, 1.0)
            by_hand[..., k * 3 + i] = np.clip(np.floor((v + 1.0) / 2.0 * 256), 0, 255)
    np.testing.assert_array_equal(np.asarray(encode(raw, low, high, 256)), by_hand)
    np.testing.assert_array_equal(np.asarray(encode(raw[0, 1], low, high, 256)), by_hand[0, 1])


def test_bad_config_errors_name_the_field():
    with pytest.raises(ValueError, match="steps"):
        TrainConfig(steps=0).validate()
    with pytest.raises(ValueError, match="learning_rate"):
        TrainConfig(learning_rate=float("nan")).validate()
    with pytest.raises(ValueError, match="setting"):
        TrainConfig(setting="unseen_table").validate()
    with pytest.raises(ValueError, match="seed"):
        toy_bc.load_or_train_toy_policy(seed="zero")


def test_head_parts_that_jax_would_clamp_or_misread_are_refused_by_name():
    """A fine index past the observation is clamped by JAX's gather (it would read another entry);
    bounds of the wrong size broadcast or fail deep in decode; low > high flips the action axis."""
    cfg = mlp.MLPConfig(obs_dim=4, chunk_len=2, action_dim=2, hidden=8, slot_embed=4, num_bins=5)
    with pytest.raises(ValueError, match="config.fine_index"):
        mlp.init(jax.random.PRNGKey(0), cfg._replace(fine_index=(1, 4)))
    params = mlp.init(jax.random.PRNGKey(0), cfg)
    for low, high, match in (([-1.0] * 3, [1.0] * 3, "action_low must have shape"),
                             ([-1.0] * 2, [1.0], "action_high must have shape"),
                             ([-1.0, 2.0], [1.0, 1.0], "action_low must be <= action_high")):
        with pytest.raises(ValueError, match=match):
            binned.make_policy(params, low, high)
    with pytest.raises(ValueError, match="fine_index"):
        binned.make_policy(params, [-1.0] * 2, [1.0] * 2, fine_index=(4,))
    fine = mlp.init(jax.random.PRNGKey(0), cfg._replace(fine_index=(0, 3)))
    assert binned.make_policy(fine, [-1.0] * 2, [1.0] * 2, fine_index=(0, 3)).logits(jnp.zeros(4)).shape == (4, 5)


def test_policy_shapes_protocol_and_bad_inputs(toy_policy):
    policy = toy_policy
    assert isinstance(policy, psmc.ChunkPolicy)
    world = make_world("training")
    obs = jax.jit(lambda w, k: w.observe(w.reset(k)))(world, jax.random.PRNGKey(0))
    assert jax.jit(policy.logits)(obs).shape == (24, 256)
    assert policy.decode(jnp.zeros(24, jnp.int32)).shape == (8, 3)
    with pytest.raises(ValueError, match="obs"):
        policy.logits(jnp.zeros(OBS_DIM + 1))
    with pytest.raises(ValueError, match="tokens"):
        policy.decode(jnp.zeros(23, jnp.int32))


def test_training_is_deterministic_for_a_seed(tiny_cache):
    _, policy = tiny_cache  # trained by the fixture from TINY
    again, info = bc.train(TINY)  # same shapes: no recompilation, only the run
    for a, b in zip(jax.tree.leaves(policy), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    assert info["final_loss"] < info["initial_loss"]
    obs, tokens, _, _ = bc.make_dataset(TINY)
    assert bc.data_hash(obs, tokens) == info["data_hash"]
    obs, tokens, _, _ = bc.make_dataset(dataclasses.replace(TINY, seed=1))
    assert bc.data_hash(obs, tokens) != info["data_hash"]


def test_cache_round_trip_npz_json_no_pickle(tiny_cache, monkeypatch):
    d, policy = tiny_cache
    stem = toy_bc.cache_stem(d, TINY)
    meta = json.loads(stem.with_suffix(".json").read_text())
    assert meta["config"] == TINY.to_json() and len(meta["data_hash"]) == 64
    with np.load(stem.with_suffix(".npz"), allow_pickle=False) as z:  # loads without pickle
        assert "params/w1" in z.files and "action_low" in z.files
    # a second call loads instead of training
    monkeypatch.setattr(toy_bc, "train", lambda *a, **k: pytest.fail("retrained despite a cache entry"))
    again = toy_bc.load_or_train_toy_policy(d, config=TINY)
    for a, b in zip(jax.tree.leaves(policy), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    loaded, meta2 = cache.load_policy(stem)
    assert meta2 == meta
    with pytest.raises(FileNotFoundError, match="stem"):
        cache.load_policy(d / "missing")


class _Retrained(Exception):
    pass


def _retrain(*args, **kwargs):
    raise _Retrained


def test_an_entry_whose_config_differs_is_trained_again_not_used(tiny_cache, monkeypatch, tmp_path):
    """The cache key is a digest of the config; an entry under it whose recorded config differs (a
    collision, a hand-edited entry) is not used: ``policies.cache.cached`` compares the meta."""
    d, policy = tiny_cache
    stem = toy_bc.cache_stem(tmp_path, TINY)
    meta = json.loads(toy_bc.cache_stem(d, TINY).with_suffix(".json").read_text())
    cache.save_policy(stem, policy, {**meta, "config": {**meta["config"], "seed": 99}})
    monkeypatch.setattr(toy_bc, "train", _retrain)
    with pytest.raises(_Retrained):
        toy_bc.load_or_train_toy_policy(tmp_path, config=TINY)
    assert cache.cached(stem, cache.load_policy, {"config": meta["config"]}) is None
    assert cache.cached(toy_bc.cache_stem(d, TINY), cache.load_policy, {"config": meta["config"]})[1] == meta
    assert cache.cached(tmp_path / "missing", cache.load_policy, {"config": meta["config"]}) is None


def test_trained_policy_beats_uniform_in_distribution(toy_policy):
    policy = toy_policy
    world = make_world("training")
    key = jax.random.PRNGKey(7)
    trained = toy_bc.summarise(toy_bc.closed_loop_success(key, policy, world, jnp.float32(0.6), jnp.zeros(64)))
    uniform = toy_bc.summarise(
        toy_bc.closed_loop_success(key, binned.uniform_policy(policy), world, jnp.float32(0.6), jnp.zeros(64))
    )
    # Uniform random chunks never place the object (measured 0/64). The trained policy succeeds
    # ~0.96 in the training setting (docs/toy_world.md, 128 episodes); with 64 episodes its binomial SE
    # is ~0.025, so 0.8 sits > 6 SE below it, while a policy that learned little (the 800-step fit on
    # 256 episodes: 0.31) or nothing (~0) fails it.
    assert uniform["success_once"] <= 0.1
    assert trained["success_once"] >= 0.8
    assert trained["actions"] < uniform["actions"]


def test_power_smc_runs_on_toy_world_and_policy(toy_policy):
    policy = toy_policy
    world = make_world("mid_episode_reposition")
    state = world.reset(jax.random.PRNGKey(0))
    # target="full" uses info["log_prob"] of the toy world (the bench tests cover target="policy")
    cfg = psmc.PowerSMCConfig(num_particles=4, horizon=2, alpha=2.5, ramp_chunks=2, resample_every=1, target="full")
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(1), policy, world, state, cfg)
    assert out.tokens.shape == (4, 2, 24)
    assert np.isfinite(out.log_evidence) and not bool(out.degenerate)
    plan = psmc.select_plan(jax.random.PRNGKey(2), out)
    assert policy.decode(plan[0]).shape == (8, 3)
