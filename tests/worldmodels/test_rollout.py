"""``worldmodels.rollout.unroll``: the scan of (act, world.step) over the chunk keys is the Python loop it
replaces, entry by entry (states before and after, actions, info), jitted or not, keys as a pytree."""
import jax
import jax.numpy as jnp
import numpy as np

from tests.helpers.tabular_problems import random_problem
from worldmodels.rollout import unroll

PROBLEM = random_problem(7, 4, 2, 2)


def _act(state, xs):
    """The chunk depends on the state and on the entry's index; the world steps with the entry's key."""
    j, key = xs
    return jnp.stack([state % 2, j % 2]).astype(jnp.int32), jax.random.fold_in(key, 1)


def test_unroll_is_the_loop_of_act_and_step():
    world, s0 = PROBLEM.world, PROBLEM.state0
    keys = (jnp.arange(6), jax.random.split(jax.random.key(3), 6))
    for fn in (unroll, jax.jit(unroll, static_argnums=(1,))):
        final, out = fn(world, _act, s0, keys)
        state = s0
        for m in range(6):
            actions, step_key = _act(state, (keys[0][m], keys[1][m]))
            nxt, info = world.step(state, actions, step_key)
            assert int(out.states[m]) == int(state) and int(out.next_states[m]) == int(nxt)
            np.testing.assert_array_equal(out.actions[m], actions)
            np.testing.assert_array_equal(out.info["log_prob"][m], info["log_prob"])
            state = nxt
        assert int(final) == int(state)
    assert len(set(np.asarray(out.states).tolist())) > 1  # the episode moves: the check compares real steps
