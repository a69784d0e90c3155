"""Two levers of the learned toy model. The ensemble (worldmodels.learned.ensemble): every step is
one member's prediction, the member drawn uniformly from the step's key; it plans inside
psmc.power_smc under jit. Data aggregation (worldmodels.learned.data.collect_planned_transitions):
the real world executes the first chunk of a plan made in the model from the real state. Training
with ``members=K`` and aggregation rounds fits K distinct members on the grown data, caches and
reloads them, and leaves the single model's cache key as it was."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import psmc
from worldmodels import toy
from worldmodels.clone import ClonableWorld
from worldmodels.learned import init_params, predict
from worldmodels.learned.data import collect_planned_transitions
from worldmodels.learned.ensemble import EnsembleWorld, ensemble_size, member
from worldmodels.learned.train import LearnedTrainConfig, load_or_train_learned_model, planner_models, preset

# one xdist worker for this module and test_learned.py's end-to-end and quality tests: the same tiny ensemble,
# planner and collection programs, compiled once
pytestmark = pytest.mark.xdist_group("learned-programs")

K = 3
# the shapes of the tiny preset's ensemble below (hidden 16, one layer, 2 members) and one planner (N = 4, P = 2):
# the three tests share their compiled programs
TINY_PLANNER = psmc.PowerSMCConfig(num_particles=4, horizon=2, ramp_chunks=2)


def stacked(k=2, hidden=16, layers=1):
    inits = [init_params(jax.random.PRNGKey(10 + i), hidden, layers) for i in range(k)]
    return inits[0]._replace(weights=jax.tree_util.tree_map(lambda *w: jnp.stack(w), *[p.weights for p in inits]))


def test_each_step_is_one_member_drawn_uniformly():
    world = toy.make_world("multi_object_seen")
    state0 = jax.jit(ClonableWorld(world).reset)(jax.random.PRNGKey(7))
    params = stacked(K)
    model = EnsembleWorld(params, world)
    assert ensemble_size(params) == K
    actions = jnp.tile(jnp.array([[0.5, -0.2, 1.0]]), (8, 1))
    n = 600
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    states, info = jax.jit(jax.vmap(model.step, in_axes=(None, None, 0)))(state0, actions, keys)
    members = np.asarray(info["member"])
    # uniform over K: each count ~ Binomial(600, 1/3), sd 11.5; 4 sd = 46
    counts = np.bincount(members, minlength=K)
    assert np.all(np.abs(counts - n / K) < 46), counts
    # each step is exactly its member's prediction with the step's second key
    one_step = jax.jit(predict)  # one program for the four checks (eager: ~150 op-by-op compilations)
    for i in range(0, n, 150):
        _, k_step = jax.random.split(keys[i])
        one, one_info = one_step(member(params, int(members[i])), world.obj_appearance, state0.inner, actions, k_step)
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[i], states.inner))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # the members differ (else the draw would be invisible)
    grip = np.asarray(states.inner.gripper)
    means = np.stack([grip[members == m].mean(0) for m in range(K)])
    assert np.ptp(means, axis=0).max() > 1e-3, means


def test_aggregation_executes_the_first_chunk_of_a_plan_in_the_model(toy_policy):
    world = toy.make_world("training")
    model = EnsembleWorld(stacked(), world)
    policy, config = toy_policy, TINY_PLANNER
    key = jax.random.PRNGKey(5)
    data = collect_planned_transitions(world, model, policy, key, 4, config)
    assert data.actions.shape == (40, 8, 3) and list(np.asarray(data.episode)) == sum(([e] * 10 for e in range(4)), [])
    # consecutive boundaries of an episode chain up, in the real world's clock
    nxt, cur = data.next_state, data.state
    assert np.array_equal(np.asarray(nxt.gripper[:9]), np.asarray(cur.gripper[1:10]))
    assert list(np.asarray(cur.t[:10])) == list(range(0, 80, 8))
    # episode 0 by hand: plan in the model from the real state, execute its first chunk for real
    # (inside psmc.power_smc under jit, the ensemble returns the state structure it was given)
    k_reset, k_run = jax.random.split(jax.random.split(key, 4)[0])
    s = world.reset(k_reset)
    for m, k in enumerate(jax.random.split(k_run, world.num_chunks)[:2]):
        k_plan, k_pick, k_step = jax.random.split(k, 3)
        out = jax.jit(psmc.power_smc)(k_plan, policy, model, s, config)
        assert jax.tree_util.tree_structure(out.final_states) == jax.tree_util.tree_structure(s)
        plan = psmc.select_plan(k_pick, out)
        actions = policy.decode(plan[0])
        np.testing.assert_allclose(np.asarray(data.actions[m]), np.asarray(actions), atol=1e-6)
        s, _ = world.step(s, actions, k_step)
        np.testing.assert_allclose(np.asarray(data.next_state.obj_pos[m]), np.asarray(s.obj_pos), atol=1e-6)


def test_members_and_aggregation_train_cache_and_keep_the_single_models_key(toy_policy, tmp_path):
    with pytest.raises(ValueError, match="members"):
        LearnedTrainConfig(members=0).validate()
    with pytest.raises(ValueError, match="aggregation_rounds"):
        LearnedTrainConfig(aggregation_rounds=-1).validate()
    # one model, no aggregation: the config's JSON (the cache key) is what it was before the levers
    assert not [k for k in LearnedTrainConfig().to_json() if k.startswith(("members", "aggregation"))]
    config = LearnedTrainConfig(**{**preset("tiny").__dict__, "members": 2, "aggregation_rounds": 1,
                                   "aggregation_episodes": 4, "aggregation_particles": TINY_PLANNER.num_particles,
                                   "aggregation_horizon": TINY_PLANNER.horizon})
    assert config.aggregation_planner() == TINY_PLANNER
    assert config.to_json()["members"] == 2 and config.to_json()["aggregation_rounds"] == 1
    assert config.digest("p") != preset("tiny").digest("p")
    params, meta = load_or_train_learned_model(toy_policy, "p", tmp_path, config)
    assert ensemble_size(params) == 2 and meta["config"]["members"] == 2
    (round1,) = meta["aggregation"]
    assert round1["added_transitions"] == 40 and meta["train_transitions"] == 57 * 10 + 40  # 64 episodes, 7 held out
    assert 0.0 <= round1["planner_success_once"] <= 1.0
    w = params.weights
    assert all(not np.array_equal(np.asarray(x[0]), np.asarray(x[1])) for x in jax.tree_util.tree_leaves(w))
    again, _ = load_or_train_learned_model(toy_policy, "p", tmp_path, config)  # from the cache
    assert all(np.array_equal(np.asarray(a), np.asarray(b))
               for a, b in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(params)))
    # the benchmark's models (one model: LearnedWorld, test_learned.py's end-to-end run)
    make, info, _ = planner_models(toy_policy, "p", toy.make_world, tmp_path, "tiny", members=2)
    assert isinstance(make("training"), EnsembleWorld) and info["members"] == 2 and info["preset"] == "tiny"
