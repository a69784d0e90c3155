"""A learned world model of the toy world (one component, several files): plan in a model trained
from logged data, act in the real world (docs/learned_world_model.md).

- ``model``: :class:`LearnedWorld` (the WorldModel protocol) and its three-stage chunk network;
- ``ensemble``: :class:`EnsembleWorld`, K such models, one member drawn per particle and chunk;
- ``data``: logged transitions of the base policy plus exploration noise (training setting only), and
  of the planner's own episodes (data aggregation);
- ``train``: optax training (one model or K members), aggregation rounds, the ``.npz`` + JSON cache,
  presets, ``planner_models`` for the benchmark;
- ``quality``: one-/ten-chunk prediction error and imagined-vs-real success per setting.
"""
from worldmodels.learned.ensemble import EnsembleWorld
from worldmodels.learned.model import LearnedParams, LearnedWorld, init_params, predict
from worldmodels.learned.train import PRESETS, LearnedTrainConfig, load_or_train_learned_model, preset

__all__ = ["EnsembleWorld", "LearnedParams", "LearnedWorld", "init_params", "predict", "PRESETS", "LearnedTrainConfig",
           "load_or_train_learned_model", "preset"]
