"""A learned world model of the toy world (one component, several files): plan in a model trained
from logged data, act in the real world (docs/learned_world_model.md).

- ``model``: :class:`LearnedWorld` (the WorldModel protocol) and its three-stage chunk network;
- ``data``: logged transitions of the base policy plus exploration noise (training setting only);
- ``train``: optax training, the ``.npz`` + JSON cache, presets, ``planner_models`` for the benchmark;
- ``quality``: one-/ten-chunk prediction error and imagined-vs-real success per setting.
"""
from worldmodels.learned.model import LearnedParams, LearnedWorld, init_params, predict
from worldmodels.learned.train import PRESETS, LearnedTrainConfig, load_or_train_learned_model, preset

__all__ = ["LearnedParams", "LearnedWorld", "init_params", "predict", "PRESETS", "LearnedTrainConfig",
           "load_or_train_learned_model", "preset"]
