"""The Meta-World multi-task policy: shapes and bad input, the .npz + JSON cache (no pickle), the
expert-plan labels of the demonstrations (a plan is what the clean expert then does, on an exact
copy), and that a few BC steps on those labels lower the loss (a tiny head: seconds)."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policies import metaworld_policy as mp
from tests.helpers.metaworld_sims import shared_world

pytestmark = pytest.mark.metaworld


def test_shapes_and_bad_obs():
    pol = mp.random_chunk_policy(3, seed=0)
    obs = jnp.zeros(39 + 3)
    assert pol.logits(obs).shape == (32, 256)
    assert pol.decode(jnp.zeros(32, jnp.int32)).shape == (8, 4)
    with pytest.raises(ValueError, match=r"obs: expected shape \(42,\)"):
        pol.logits(jnp.zeros(39))
    with pytest.raises(ValueError, match="task: 'reach-v3' is not one of"):
        mp.task_onehot("reach-v3", mp.DEFAULT_TASKS)
    with pytest.raises(ValueError, match="dagger_rounds"):
        mp.MetaWorldTrainConfig(dagger_rounds=-1).validate()
    with pytest.raises(ValueError, match="learning_rate"):  # the shared fit check (policies.bc.HeadFitConfig)
        mp.MetaWorldTrainConfig(learning_rate=0.0).validate()


def test_cache_round_trip_without_pickle(tmp_path):
    pol = mp.random_chunk_policy(3, seed=1)
    mp.save(tmp_path / "p", pol, {"config": {"x": 1}})
    back, meta = mp.load(tmp_path / "p")
    obs = jax.random.normal(jax.random.key(0), (42,))
    assert np.array_equal(np.asarray(back.logits(obs)), np.asarray(pol.logits(obs))) and back.num_tasks == 3
    with np.load(tmp_path / "p.npz", allow_pickle=False) as data:  # loads without pickle
        assert "params/w1" in data.files


def test_demonstration_labels_are_the_experts_next_actions_and_bc_learns_them():
    ex = shared_world("pick-place-v3").executor
    x, plans, _ = mp.demonstrations(ex, 0, 3, [5], steps=24, chunk_len=8, noise=0.0, seed=0)
    assert x.shape == (24, 42) and plans.shape == (24, 8, 4)
    # without noise the demonstration executes the plan's first action: the plan from step t is the
    # plan from t+1 shifted by one (the expert is a function of the state; the copy is exact)
    assert np.array_equal(plans[1:, :-1], plans[:-1, 1:])
    cfg = dataclasses.replace(mp.MetaWorldTrainConfig(), steps=120, hidden=64, slot_embed=8, batch_size=24,
                              learning_rate=5e-3)
    _, info = mp.train(cfg, x, plans)
    assert info["final_loss"] < 0.8 * info["initial_loss"]
