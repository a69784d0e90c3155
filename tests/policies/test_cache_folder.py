"""A cache folder that cannot be created is refused, naming ``cache_dir``, before any training starts
(policies.cache.ensure_cache_dir, called by every load_or_train: toy, ManiSkill and Meta-World policies,
the learned toy world model). The training is replaced by one that fails the test if it is reached."""
import pytest

import policies.toy_policy as toy_policy
import worldmodels.learned.train as learned_train


def _no_training(*args, **kwargs):
    raise AssertionError("training started before the cache folder was checked")


def test_toy_policy_cache_under_a_file_is_refused_before_training(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setattr(toy_policy, "train", _no_training)
    with pytest.raises(OSError, match="cache_dir: cannot create the cache folder"):
        toy_policy.load_or_train_toy_policy(blocker / "policies", seed=0)


def test_learned_model_cache_under_a_file_is_refused_before_training(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setattr(learned_train, "train", _no_training)
    with pytest.raises(OSError, match="cache_dir: cannot create the cache folder"):
        learned_train.load_or_train_learned_model(object(), "some-policy", blocker / "worldmodels", "tiny")
