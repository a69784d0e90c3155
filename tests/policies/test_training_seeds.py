"""Every training configuration refuses a seed JAX and numpy would not take as given, by name, before any work:
a negative seed (numpy's seed sequences refuse it) and 2**32 (JAX's PRNGKey keeps the low 32 bits: seed 0)."""
from __future__ import annotations

import dataclasses

import pytest

from policies.bc import TrainConfig
from policies.maniskill_policy import ManiSkillTrainConfig
from policies.metaworld_policy import MetaWorldTrainConfig
from worldmodels.learned.train import LearnedTrainConfig

CONFIGS = (TrainConfig(), ManiSkillTrainConfig(), MetaWorldTrainConfig(), LearnedTrainConfig())


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: type(c).__name__)
def test_a_seed_outside_32_bits_is_refused_by_name(config):
    for good in (0, 2**32 - 1):
        dataclasses.replace(config, seed=good).validate()
    for bad in (-1, 2**32, True, 1.0):
        with pytest.raises(ValueError, match=r"seed: expected an int in \[0, 2\*\*32 - 1\]"):
            dataclasses.replace(config, seed=bad).validate()
