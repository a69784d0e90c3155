"""The learned toy world model (worldmodels.learned*): it trains below a stated held-out error on
training-setting transitions, it satisfies the WorldModel protocol under jit and vmap and inside
psmc.power_smc, its quality metrics are exact for the clone, its cache round-trips, and
`python -m bench toy --world-model learned` runs end to end and resumes."""
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bench.__main__ as cli
import psmc
from bench.experiment import pytree_fingerprint
from bench.store import ConfigMismatchError, RunStore
from policies import mlp
from policies.binned import BinnedChunkPolicy
from worldmodels import toy
from worldmodels.clone import ClonableWorld, clonable
from worldmodels.learned import LearnedWorld, init_params
from worldmodels.learned.ensemble import EnsembleWorld
from worldmodels.learned.quality import quality_report
from worldmodels.learned.train import (PRESETS, LearnedTrainConfig, load_model, load_or_train_learned_model, save_model,
                                       train)


def random_policy(seed=3):
    params = mlp.init(jax.random.PRNGKey(seed), mlp.MLPConfig())
    return BinnedChunkPolicy(params, -jnp.ones(3, jnp.float32), jnp.ones(3, jnp.float32))


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


# A small, fast config (256 episodes, 800 steps: ~17 s on the loaded 2-core CPU, against 41 s for the 384 x 1500
# of before; measured there with 600 steps: gripper 0.012, target 0.031, holder 0.91, loss -12.7, inside the bounds).
SMALL = LearnedTrainConfig(num_episodes=256, steps=800, batch_size=128, hidden=64, seed=0)


def test_trains_below_stated_heldout_error(toy_policy):
    """Held-out one-chunk errors on training-setting transitions (the last 10% of the episodes,
    mode prediction). Stated bounds and why they hold: the gripper moves up to 0.8 per chunk with
    noise std 0.002 * sqrt(8) = 0.006 per axis, so a model that learned the controller is below 0.02
    (never moving would be ~0.25); the target object's error is dominated by grasps and releases
    that may or may not happen (the world's own randomness: its resampled copy errs ~0.007 per
    chunk), so < 0.05 (never moving: ~0.07); who holds what after the chunk is random only when a
    grasp or slip is attempted (~6% of chunks), so the mode matches > 0.85 of the time. Each bound
    is also checked against the untrained model, so the test fails if training does nothing."""
    policy = toy_policy
    params, info = train(policy, SMALL)
    h = info["heldout"]
    assert info["heldout_transitions"] == 26 * 10 and info["train_transitions"] == 230 * 10
    assert h["gripper_error"] < 0.02, h
    assert h["target_error"] < 0.05, h
    assert h["holder_accuracy"] > 0.85, h
    assert h["closed_accuracy"] > 0.95, h
    assert info["final_loss"] < info["initial_loss"] - 5.0, info
    # the same bounds fail for the untrained weights (the scales are the trained ones)
    from worldmodels.learned.data import collect_transitions
    from worldmodels.learned.train import heldout_metrics, split

    world = toy.make_world("training")
    data = collect_transitions(world, policy, jax.random.fold_in(jax.random.PRNGKey(0), 1), SMALL.num_episodes,
                               SMALL.exploration())
    _, heldout = split(data, SMALL.num_episodes, SMALL.heldout_fraction)
    untrained = init_params(jax.random.PRNGKey(5), SMALL.hidden)._replace(gripper_scale=params.gripper_scale,
                                                                          obj_scale=params.obj_scale)
    u = heldout_metrics(untrained, world, heldout)
    assert u["gripper_error"] > 0.1 and u["target_error"] > h["target_error"], u


def _setup(setting="multi_object_seen"):
    world = toy.make_world(setting)
    env = ClonableWorld(world)
    model = LearnedWorld(init_params(jax.random.PRNGKey(1), 32), world)
    return env, model, jax.jit(env.reset)(jax.random.PRNGKey(7))


def test_protocol_under_jit_vmap_and_power_smc():
    env, model, state0 = _setup()
    actions = jnp.tile(jnp.array([[0.5, -0.2, 1.0]]), (8, 1))
    step = jax.jit(model.step)
    s1, info = step(state0, actions, jax.random.PRNGKey(0))
    # same pytree structure, shapes and dtypes as the real environment's state
    real, real_info = jax.jit(env.step)(state0, actions, None)
    assert jax.tree_util.tree_structure(s1) == jax.tree_util.tree_structure(real)
    assert all(a.shape == b.shape and a.dtype == b.dtype for a, b in
               zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(real)))
    assert info["success"].shape == (8,) and info["success"].dtype == jnp.bool_
    assert info["log_prob"].shape == () and np.isfinite(float(info["log_prob"]))
    # static scene copied from the true state, clock advanced by K, carried stream untouched
    for f in ("obj_present", "obj_id", "rec_pos", "rec_present", "rec_id", "target_obj", "target_rec",
              "phrase_id", "table_id", "obs_key"):
        assert leaves_equal(getattr(s1.inner, f), getattr(state0.inner, f)), f
    assert int(s1.inner.t) == 8 and leaves_equal(s1.rng, state0.rng)
    assert int(s1.inner.held) in (-1, 0, 1)
    # deterministic for a key, stochastic across keys
    assert leaves_equal(step(state0, actions, jax.random.PRNGKey(0)), s1)
    many = jax.jit(jax.vmap(model.step, in_axes=(None, None, 0)))(state0, actions, jax.random.split(jax.random.PRNGKey(2), 16))
    assert np.unique(np.asarray(many[0].inner.gripper).round(6), axis=0).shape[0] > 1
    # vmap over states equals the per-state calls (both compiled: the un-jitted path is the bare call below)
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), state0)
    states = states._replace(inner=states.inner._replace(gripper=states.inner.gripper.at[1].set(jnp.array([0.2, 0.1]))))
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    batched = jax.jit(jax.vmap(model.step))(states, jnp.stack([actions, actions]), keys)
    for i in range(2):
        one = step(jax.tree_util.tree_map(lambda x: x[i], states), actions, keys[i])
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[i], batched))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # a bare ToyState works too, un-jitted (the same leaves as the jitted call on the wrapped state);
    # observe is the toy world's on the imagined state
    bare, _ = model.step(state0.inner, actions, jax.random.PRNGKey(0))
    assert leaves_equal(bare, s1.inner)
    np.testing.assert_array_equal(np.asarray(model.observe(s1)), np.asarray(env.world.observe(s1.inner)))
    # inside psmc.power_smc, unchanged
    config = psmc.PowerSMCConfig(num_particles=8, horizon=10, ess_threshold=0.999)
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(4), random_policy(), model, state0, config)
    assert out.tokens.shape == (8, 10, 24) and not bool(out.degenerate)
    assert jax.tree_util.tree_structure(out.final_states) == jax.tree_util.tree_structure(state0)
    assert np.all(np.asarray(out.final_states.inner.t) == 80)


def test_bad_input_is_refused_with_the_argument_named():
    env, model, state0 = _setup()
    with pytest.raises(ValueError, match="actions"):
        model.step(state0, jnp.zeros((4, 3)), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="num_episodes"):
        LearnedTrainConfig(num_episodes=1).validate()
    with pytest.raises(ValueError, match="setting"):
        LearnedTrainConfig(setting="unseen_objects").validate()
    with pytest.raises(ValueError, match="noisy_chunk_prob"):
        LearnedTrainConfig(noisy_chunk_prob=1.5).validate()
    with pytest.raises(ValueError, match="preset"):
        load_or_train_learned_model(random_policy(), "x", config="huge")
    with pytest.raises(ValueError, match="policy_id"):
        load_or_train_learned_model(random_policy(), "")


# The quality test and the end-to-end run compute quality reports of models of the same shapes (one episode, 8
# plans, an ensemble of 2 at the tiny preset's hidden 16 x 1 layer, a policy of MLPConfig()), and the end-to-end
# run fits the tiny ensemble of 2 that test_learned_levers.py fits too: on one worker, one after the other, they
# share the compiled programs (the same group there).
SHARED_PROGRAMS = pytest.mark.xdist_group("learned-programs")


@SHARED_PROGRAMS
def test_quality_metrics_are_exact_for_the_clone():
    """The clone imagines exactly what happens: zero error, every imagined success is real (through
    the scheduled reposition). A model that is wrong (an untrained learned one) shows errors, on the
    same real episode (an untrained ensemble of two)."""
    policy = random_policy()
    envs = lambda s: clonable(toy.make_world(s))
    members = [init_params(jax.random.PRNGKey(k), PRESETS["tiny"].hidden, PRESETS["tiny"].layers) for k in (1, 2)]
    untrained = members[0]._replace(weights=jax.tree_util.tree_map(lambda *w: jnp.stack(w), *[m.weights for m in members]))
    rep = quality_report(envs, {"clone": envs, "untrained": lambda s: EnsembleWorld(untrained, toy.make_world(s))},
                         policy, ["mid_episode_reposition"], episodes=1, plans=8)["mid_episode_reposition"]
    c, u = rep["clone"], rep["untrained"]
    for block in ("one_chunk", "ten_chunk"):
        assert c[block]["gripper"] == 0.0 and c[block]["target"] == 0.0 and c[block]["holder"] == 1.0, c
    assert c["one_chunk"]["success_flags"] == 1.0 and c["ten_chunk"]["success_once_agrees"] == 1.0
    assert c["plans"]["imagined_success"] == c["plans"]["real_success"]
    assert c["plans"]["n"] == 8 and c["one_chunk"]["transitions"] == 10
    assert u["one_chunk"]["gripper"] > 0.01 and u["ten_chunk"]["gripper"] > 0.01, u


def test_training_is_deterministic_and_the_cache_round_trips(tmp_path, toy_policy):
    policy = toy_policy  # the policy notebook 03 trains its tiny model with: the same programs, compiled once per run
    tiny = PRESETS["tiny"]
    a, info_a = train(policy, tiny)
    b, info_b = train(policy, tiny)
    assert leaves_equal(a, b) and info_a["data_hash"] == info_b["data_hash"]
    other, _ = train(policy, LearnedTrainConfig(**{**tiny.to_json(), "temperatures": tuple(tiny.temperatures), "seed": 1}))
    assert not leaves_equal(a, other)
    save_model(tmp_path / "m", a, {"k": 1})
    loaded, meta = load_model(tmp_path / "m")
    assert leaves_equal(loaded, a) and meta == {"k": 1}
    with np.load(tmp_path / "m.npz", allow_pickle=False) as data:  # plain arrays, no pickle
        assert all(data[k].dtype != object for k in data.files)
    with pytest.raises(FileNotFoundError, match="stem"):
        load_model(tmp_path / "absent")


@SHARED_PROGRAMS
def test_bench_toy_learned_end_to_end_and_resume(tmp_path, capsys):
    out, cache = str(tmp_path / "run"), str(tmp_path / "cache")
    # one setting: the CLI path end to end (averages over settings: test_setting_averaged_quality_pools_...)
    argv = ["toy", "--profile", "smoke", "--settings", "multi_object_seen", "--episodes", "1",
            "--methods", "baseline", "psmc", "--policy-init", "random", "--world-model", "learned",
            "--learned-model", "tiny", "--learned-members", "2", "--learned-cache", cache, "--out", out,
            "--no-progress", "--no-plot", "--bootstrap", "20"]
    assert cli.main(argv) == 0
    md = capsys.readouterr().out
    assert "world model learned" in md and "`learned`" in md
    config = json.load(open(f"{out}/config.json"))
    assert config["world_model"] == "learned"
    # the learned model's default protocol (bench/toy.py LEARNED_DEFAULTS), recorded
    assert config["replan_every"] == 1 and config["methods"]["psmc"]["horizon"] == 3
    model_info = config["world"]["learned_model"]
    assert model_info["preset"] == "tiny" and len(model_info["fingerprint"]) == 16
    assert model_info["members"] == 2 and "aggregation_rounds" not in model_info
    cached = [f for f in os.listdir(cache) if f.endswith(".npz")]
    assert len(cached) == 1 and model_info["digest"] in cached[0]
    params, _ = load_model(os.path.join(cache, cached[0][:-4]))
    assert pytree_fingerprint(params) == model_info["fingerprint"]
    quality = json.load(open(f"{out}/model_quality.json"))
    assert set(quality["settings"]) == {"multi_object_seen"}
    assert set(quality["settings"]["multi_object_seen"]) == {"learned", "resampled"}
    assert "World model `learned`" in open(f"{out}/model_quality.md").read()
    episodes = sorted(os.path.relpath(os.path.join(r, n), out) for r, _, ns in os.walk(f"{out}/episodes") for n in ns)
    assert len(episodes) == 1 * 2
    # resume: the cached model is loaded (not retrained), nothing is rerun
    mtime = os.path.getmtime(os.path.join(cache, cached[0]))
    assert cli.main([*argv, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "0 episodes run, 2 kept from disk" in err and "training learned" not in err
    assert os.path.getmtime(os.path.join(cache, cached[0])) == mtime
    # the model's fingerprint is part of the compared config: another model is refused on resume
    other = {**config, "world": {**config["world"], "learned_model": {**model_info, "fingerprint": "0" * 16}}}
    with pytest.raises(ConfigMismatchError, match="learned_model"):
        RunStore.open(out, other, resume=True)


# -- the sampled futures and their log-densities (constructed model, no training) ----------------

def _small_params(hidden=32, seed=1):
    """Random weights of ``init_params``' shapes and scales drawn in NumPy (no per-op compilation),
    with small, per-axis unequal displacement scales (so that a density in the wrong units shows) and
    read-out biases that move the gripper by (0.5, -0.5) scaled units, make an object stay put with
    probability ~0.8 and step k succeed with probability sigmoid(-2 + 4k / 7): far from 1/2, so that a
    draw of the complementary event shows in the frequencies."""
    from worldmodels.learned.model import NETS, LearnedParams

    rng = np.random.default_rng(seed)
    weights = {}
    for name, (d_in, d_out) in NETS.items():
        sizes = [d_in, hidden, hidden, d_out]
        for j, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            scale = 0.1 if j == len(sizes) - 2 else 1.0
            weights[f"{name}/w{j}"] = jnp.asarray(scale * rng.standard_normal((a, b)) / np.sqrt(a), jnp.float32)
            weights[f"{name}/b{j}"] = np.zeros(b, np.float32)
    weights["global/b2"][0:2] = [0.5, -0.5]
    weights["object/b2"][4] = 1.5
    weights["success/b2"][:] = np.linspace(-2.0, 2.0, 8)
    weights = {k: jnp.asarray(v) for k, v in weights.items()}
    return LearnedParams(weights, jnp.array([0.03, 0.05], jnp.float32), jnp.array([0.02, 0.04], jnp.float32))


@pytest.fixture(scope="module")
def sampled_chunks():
    """4000 chunks sampled from an untrained model with displacement scales 0.02-0.05, from a
    constructed two-object state away from the table's edges (gripper (0.1, -0.2), objects at (0.3,
    0.2) and (-0.4, 0.1)): no sampled position is clipped, so every sample has a density. Also the
    distributions' parameters from the model's nets (stage_one; stage_two and the success logits on
    each realised holder and move)."""
    from worldmodels.learned.model import predict, stage_one, stage_two, success_logits

    app = toy.make_world("multi_object_seen").obj_appearance
    i32, f32 = jnp.int32, jnp.float32
    state = toy.ToyState(
        gripper=jnp.array([0.1, -0.2], f32), closed=jnp.bool_(False), held=i32(-1),
        obj_pos=jnp.array([[0.3, 0.2], [-0.4, 0.1]], f32), obj_present=jnp.array([True, True]),
        obj_id=jnp.array([2, 5], i32), rec_pos=jnp.array([[0.5, -0.5], [0.0, 0.0]], f32),
        rec_present=jnp.array([True, False]), rec_id=jnp.array([0, 0], i32), target_obj=i32(0), target_rec=i32(0),
        phrase_id=i32(0), table_id=i32(0), t=i32(0), obs_key=jnp.array([1, 2], jnp.uint32))
    params = _small_params()
    actions = jnp.tile(jnp.array([[0.4, -0.3, 1.0]], jnp.float32), (8, 1))

    @jax.jit
    def run(keys):
        new, info = jax.vmap(lambda k: predict(params, app, state, actions, k))(keys)
        one = stage_one(params, app, state, actions)
        moves = (new.gripper - state.gripper) / params.gripper_scale
        two = jax.vmap(lambda h, mv: stage_two(params, app, state, actions, h, mv))(new.held, moves)
        succ = jax.vmap(lambda h, o: success_logits(params, state, actions, h, o))(new.held, new.obj_pos)
        return new, info, one, two, succ

    new, info, one, two, succ = jax.tree_util.tree_map(np.asarray, run(jax.random.split(jax.random.PRNGKey(0), 4000)))
    state, params = jax.tree_util.tree_map(np.asarray, (state, params))
    assert np.all(np.abs(new.gripper) < 0.99) and np.all(np.abs(new.obj_pos[:, state.obj_present]) < 0.99)
    return state, params, new, info, one, two, succ


def _normal_logpdf(x, mean, std):
    return np.sum(-0.5 * ((x - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi), axis=-1)


def test_log_prob_of_a_sampled_chunk_is_the_density_of_the_realised_sample(sampled_chunks):
    """info["log_prob"] of each sampled chunk against an independent NumPy density of what the sample
    realised, read off the next state (not off the model's noise): log softmax of the holder logits
    at the realised holder; N(gripper displacement; scale * mean, scale * std); per present object
    slot: held after the chunk -> N(position; gripper after + scale * mean, scale * std); position
    unchanged -> log sigmoid(stay logit); moved -> log sigmoid(-stay logit) + N(position; old position
    + scale * mean, scale * std). The parameters come from the model's nets on the realised holder
    and move: the test checks the density, not the nets. The samples cover every branch."""
    state, params, new, info, one, two, succ = sampled_chunks
    logits = one.holder_logits.astype(np.float64)
    finite = np.isfinite(logits)
    log_softmax = np.where(finite, logits - np.log(np.sum(np.exp(logits[finite]))), -np.inf)
    g_std = params.gripper_scale * np.exp(one.gripper_log_std)
    expected = log_softmax[new.held + 1] + _normal_logpdf(new.gripper - state.gripper,
                                                          params.gripper_scale * one.gripper_mean, g_std)
    o_mean, o_std = params.obj_scale * two.obj_mean, params.obj_scale * np.exp(two.obj_log_std)
    stay = two.stay_logit.astype(np.float64)
    counts = {"held": 0, "stayed": 0, "moved": 0}
    for k in np.flatnonzero(state.obj_present):
        held = new.held == k
        stayed = ~held & np.all(new.obj_pos[:, k] == state.obj_pos[k], axis=-1)
        moved = ~held & ~stayed
        expected = expected + np.where(held, _normal_logpdf(new.obj_pos[:, k], new.gripper + o_mean[:, k], o_std[:, k]), 0.0)
        expected = expected + np.where(stayed, -np.log1p(np.exp(-stay[:, k])), 0.0)
        expected = expected + np.where(moved, -np.log1p(np.exp(stay[:, k])) + _normal_logpdf(
            new.obj_pos[:, k], state.obj_pos[k] + o_mean[:, k], o_std[:, k]), 0.0)
        for name, flag in (("held", held), ("stayed", stayed), ("moved", moved)):
            counts[name] += int(flag.sum())
    assert min(counts.values()) > 50 and state.obj_present.sum() == 2, counts
    np.testing.assert_allclose(info["log_prob"], expected, rtol=1e-4, atol=2e-3)


def test_sampled_futures_follow_the_model_distributions(sampled_chunks):
    """Over the 4000 sampled chunks: the holder's frequencies are softmax(holder logits); a slot not
    held after the chunk stays put with probability E[sigmoid(stay logit)] (the logit depends on the
    sampled holder and move: averaged over the samples); the gripper's mean displacement is scale *
    mean; the success frequency of steps 0 and 7 is E[sigmoid(success logit)]. Each within 4 standard
    errors of the 4000 samples (Bernoulli, or Gaussian with the model's own std)."""
    state, params, new, info, one, two, succ = sampled_chunks
    n = new.held.shape[0]
    logits = one.holder_logits.astype(np.float64)
    p_holder = np.exp(logits - np.max(logits))
    p_holder /= p_holder.sum()
    for h in (-1, 0, 1):
        p = p_holder[h + 1]
        assert abs(np.mean(new.held == h) - p) <= 4 * np.sqrt(p * (1 - p) / n), (h, p)
    d = new.gripper - state.gripper
    std = params.gripper_scale * np.exp(one.gripper_log_std)
    assert np.all(np.abs(d.mean(0) - params.gripper_scale * one.gripper_mean) <= 4 * std / np.sqrt(n))
    p_stay = 1.0 / (1.0 + np.exp(-two.stay_logit.astype(np.float64)))
    stayed = np.all(new.obj_pos == state.obj_pos[None], axis=-1)
    for k in range(2):
        free = new.held != k
        p = p_stay[free, k]
        assert abs(stayed[free, k].mean() - p.mean()) <= 4 * np.sqrt(np.sum(p * (1 - p))) / free.sum(), k
    p_success = 1.0 / (1.0 + np.exp(-succ.astype(np.float64)))
    for k in (0, 7):
        p = p_success[:, k]
        assert abs(info["success"][:, k].mean() - p.mean()) <= 4 * np.sqrt(np.sum(p * (1 - p))) / n + 1e-12, k


def test_setting_averaged_quality_pools_real_given_imagined_over_the_plans():
    """Two settings: 2 imagined successes of which 2 real (1.0) and 6 imagined of which none real
    (0.0): pooled over the 8 imagined-success plans P(real | imagined) = 2 / 8 = 0.25 (the mean of
    the two ratios, 0.5, would weigh a setting by its count of settings, not of plans); the other
    entries are plain means of the settings' values, by hand."""
    from worldmodels.learned.quality import _mean

    def q(g, i, r, n_img, rgi):
        return {"one_chunk": {"gripper": g, "target": 2 * g, "holder": 0.5, "success_flags": 0.75},
                "ten_chunk": {"gripper": 3 * g, "target": g, "holder": 0.25, "success_once_agrees": 1.0},
                "plans": {"imagined_success": i, "real_success": r, "n_imagined_success": n_img,
                          "real_given_imagined": rgi}}

    avg = _mean([q(0.1, 0.25, 0.5, 2, 1.0), q(0.3, 0.75, 0.0, 6, 0.0)])
    assert avg["plans"]["real_given_imagined"] == pytest.approx(0.25)
    assert avg["plans"]["imagined_success"] == pytest.approx(0.5) and avg["plans"]["real_success"] == pytest.approx(0.25)
    assert avg["one_chunk"]["gripper"] == pytest.approx(0.2) and avg["ten_chunk"]["gripper"] == pytest.approx(0.6)
    assert avg["one_chunk"]["target"] == pytest.approx(0.4)
    assert _mean([q(0.1, 0.0, 0.0, 0, None)])["plans"]["real_given_imagined"] is None


def test_one_chunk_errors_are_read_at_the_instructed_target_slot():
    """quality's per-transition errors on two constructed states that differ in the gripper by (0.3,
    0.4) (error 0.5), in object slot 1 by (0.6, 0.8) (1.0) and not in slot 0: with target_obj = 1
    the target error is 1.0, with target_obj = 0 it is 0; the holder match is 1 iff held agrees."""
    from worldmodels.learned.quality import _errors

    def state(gripper, obj1, held, target):
        return toy.ToyState(
            gripper=jnp.array(gripper, jnp.float32), closed=jnp.bool_(False), held=jnp.int32(held),
            obj_pos=jnp.array([[0.1, 0.1], obj1], jnp.float32), obj_present=jnp.array([True, True]),
            obj_id=jnp.array([0, 1], jnp.int32), rec_pos=jnp.zeros((2, 2), jnp.float32),
            rec_present=jnp.array([True, False]), rec_id=jnp.zeros(2, jnp.int32), target_obj=jnp.int32(target),
            target_rec=jnp.int32(0), phrase_id=jnp.int32(0), table_id=jnp.int32(0), t=jnp.int32(0),
            obs_key=jnp.zeros(2, jnp.uint32))

    for target, want in ((1, 1.0), (0, 0.0)):
        e = _errors(state([0.0, 0.0], [0.2, -0.3], -1, target), state([0.3, 0.4], [0.8, 0.5], 0, target))
        assert float(e["gripper"]) == pytest.approx(0.5) and float(e["target"]) == pytest.approx(want, abs=1e-6)
        assert float(e["holder"]) == 0.0
    assert float(_errors(state([0, 0], [0, 0], 1, 0), state([0, 0], [0, 0], 1, 0))["holder"]) == 1.0
