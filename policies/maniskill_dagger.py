"""DAgger rounds for the ManiSkill base policy: the learner drives, the expert labels.

Behaviour cloning alone trains on the states the expert visits (plus DART kicks); sampled at T = 0.6
the learner drifts to states the expert never shows it (a slightly pushed cube, fingers closed
beside it) and does not recover. A DAgger round (Ross et al., 2011) runs the current learner closed
loop on the training setting and, at every chunk boundary ``s_t`` (the only states where the chunk
policy is queried), labels ``s_t`` with the expert's exact ``K``-step plan from ``s_t``: the expert
(:func:`policies.maniskill_expert.expert_action`) is rolled out ``K`` clean steps from a copy of
``s_t`` and its actions are the label, then the copy is dropped and the learner's own chunk is
executed from ``s_t``. The expert is deterministic and so is physics away from contact, so the label
is what the expert would do from there (the same guarantee as the plan labels of the demonstrations;
at the grasp a CPU step also depends on the env's history: docs/maniskill.md, "Determinism").

Cost per episode: ``2 x steps`` simulator steps (the expert's look-ahead and the learner's move).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policies.maniskill_expert import PickCubeExpertConfig, expert_action
from psmc.decoding import sample_chunk
from worldmodels.rollout import unroll


def expert_plan(world1, state, key, chunk_len: int, config: PickCubeExpertConfig = PickCubeExpertConfig()):
    """float32[K, 4]: the clean expert's next ``chunk_len`` actions from ``state`` on the chunk_len=1
    world ``world1`` (the state copy it steps is discarded)."""

    def body(s, k):
        a = expert_action(world1.observe(s), config)
        s2, _ = world1.step(s, a[None], k)
        return s2, a

    _, plan = jax.lax.scan(body, state, jax.random.split(key, chunk_len))
    return plan


class _SingleSteps(NamedTuple):
    """``world1`` (chunk_len 1) stepping a chunk of K actions one at a time, one key each."""

    world1: Any

    def step(self, state, actions, key):
        def move(s, xs):
            a, k = xs
            return self.world1.step(s, a[None], k)[0], None

        return jax.lax.scan(move, state, (actions, jax.random.split(key, actions.shape[0])))[0], {}


def learner_episodes(world1, policy, steps: int, chunk_len: int, config: PickCubeExpertConfig = PickCubeExpertConfig()):
    """jit(vmap) learner episodes labelled by the expert: (key[E], temperature) -> obs float32[E, C, D],
    plan float32[E, C, K, 4] (the expert's plan from each chunk boundary), executed float32[E, C, K, 4]
    (the learner's decoded chunk, which is what moves the episode on); C = steps // K. One
    ``worldmodels.rollout.unroll`` per episode, the label recorded as its ``aux``.

    Episode ``i`` resets from ``jax.random.split(key[i])[0]``.
    """
    num_chunks = steps // chunk_len

    def episode(key, temperature):
        k_reset, k_run = jax.random.split(key)

        def act(s, k):
            k_plan, k_sample, k_step = jax.random.split(k, 3)
            obs = world1.observe(s)
            plan = expert_plan(world1, s, k_plan, chunk_len, config)  # stepped first: the host calls' order
            return policy.decode(sample_chunk(k_sample, policy, obs, temperature)), k_step, (obs, plan)

        _, out = unroll(_SingleSteps(world1), act, world1.reset(k_reset), jax.random.split(k_run, num_chunks))
        return (*out.aux, out.actions)

    return jax.jit(jax.vmap(episode, in_axes=(0, None)))


def dagger_examples(world1, policy, key, num_episodes: int, steps: int, chunk_len: int, temperature: float,
                    config: PickCubeExpertConfig = PickCubeExpertConfig(), batch: int = 64):
    """One DAgger round on ``world1`` (a chunk_len=1 world of the TRAINING setting).

    Returns obs float32[S, D] and expert-plan labels float32[S, K, 4], S = num_episodes * (steps // K),
    one example per chunk boundary of the learner's episodes (sampled at ``temperature``).
    """
    if world1.chunk_len != 1:
        raise ValueError(f"world1 must have chunk_len 1 (one expert decision per step), got {world1.chunk_len}")
    if not (isinstance(steps, int) and isinstance(chunk_len, int) and 1 <= chunk_len <= steps):
        raise ValueError(f"steps ({steps!r}) and chunk_len ({chunk_len!r}): expected ints with 1 <= chunk_len <= steps")
    if not (np.isfinite(temperature) and temperature >= 0):
        raise ValueError(f"temperature: expected a finite number >= 0, got {temperature!r}")
    run = learner_episodes(world1, policy, steps, chunk_len, config)
    keys = jax.random.split(key, num_episodes)
    outs = [run(keys[i:i + batch], jnp.float32(temperature)) for i in range(0, num_episodes, batch)]
    obs = np.concatenate([np.asarray(o[0]) for o in outs])
    plan = np.concatenate([np.asarray(o[1]) for o in outs])
    return (obs.reshape(-1, obs.shape[-1]).astype(np.float32),
            plan.reshape(-1, chunk_len, plan.shape[-1]).astype(np.float32))
