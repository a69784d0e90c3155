"""An ensemble of learned toy world models: the planner's particles cover what the data leave open.

One learned model (``worldmodels.learned.model``) is one guess at the dynamics: where the training
data are thin (the OOD settings' states), its errors are systematic, and every particle of a plan
inherits the same error. An ensemble of K models trained on bootstrap resamples of the same data
from different initial weights (``LearnedTrainConfig(members=K)``, ``worldmodels.learned.train``)
disagrees exactly where the data do not pin the dynamics down (epistemic uncertainty, as in PETS:
Chua et al. 2018).

:class:`EnsembleWorld` steps like :class:`~worldmodels.learned.model.LearnedWorld` (WorldModel
protocol, the same state pytree), with one member per call: **the member is drawn from the step's
key, afresh for every particle and chunk** (PETS's "TS-1" propagation). Why per chunk and not once
per particle for the whole plan ("TS-inf"): a plan starts from the real state, a
``CloneState(inner=ToyState, rng)`` the environment made, and the WorldModel protocol returns the
state's own pytree structure, so there is no slot in which a particle could carry its member; and
the planner's key is fresh per particle and chunk, so nothing else identifies a particle across
chunks. Under resampling a particle's future is then imagined in a mixture of the members, which
the weights do not see: the target stays policy-only (paper.md A.6: the incremental weight is the
policy's log-probability of the chunk at the imagined observation, never the model's).

params: a :class:`~worldmodels.learned.model.LearnedParams` whose weight leaves carry a leading
member axis [K, ...] (the scales are shared: they are the data's, not a member's).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax

from worldmodels.clone import CloneState
from worldmodels.learned.model import LearnedParams, LearnedWorld, predict

Array = jax.Array


def ensemble_size(params: LearnedParams) -> int:
    """K: the leading axis of the weight leaves."""
    return int(jax.tree_util.tree_leaves(params.weights)[0].shape[0])


def member(params: LearnedParams, index) -> LearnedParams:
    """Member ``index`` (int or traced int32[]) of stacked ``params``: one model's LearnedParams."""
    return LearnedParams(jax.tree_util.tree_map(lambda w: w[index], params.weights), params.gripper_scale,
                         params.obj_scale)


class EnsembleWorld(NamedTuple):
    """K learned toy models as one world model (a pytree; WorldModel protocol); see the module
    docstring. world: the setting's ``ToyWorld`` (observe and appearance, never dynamics)."""

    params: LearnedParams
    world: Any

    # the setting's face, as LearnedWorld's (they read only ``self.world``)
    chunk_len = LearnedWorld.chunk_len
    episode_steps = LearnedWorld.episode_steps
    num_chunks = LearnedWorld.num_chunks
    observe = LearnedWorld.observe

    def step(self, state: Any, actions: Array, key: Array) -> tuple[Any, dict]:
        """One imagined chunk (actions float[K, 3]) of a member drawn uniformly with ``key``;
        ``info`` as LearnedWorld's plus ``member`` int32[]."""
        k_member, k_step = jax.random.split(key)
        index = jax.random.randint(k_member, (), 0, ensemble_size(self.params))
        one = member(self.params, index)
        inner = state.inner if isinstance(state, CloneState) else state
        nxt, info = predict(one, self.world.obj_appearance, inner, actions, k_step)
        info = {**info, "member": index}
        return (CloneState(nxt, state.rng) if isinstance(state, CloneState) else nxt), info
