"""``worldmodels.rollout.unroll``: the scan of (act, world.step) over the chunk keys is the Python loop it
replaces, entry by entry (states before and after, actions, info), jitted or not, keys as a pytree."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


def test_unroll_records_what_act_returns_third():
    """aux (here the boundary state's parity and the entry's index) is stacked per chunk, in order;
    without it Unrolled.aux is None; four items are refused."""
    world, s0 = PROBLEM.world, PROBLEM.state0
    keys = (jnp.arange(5), jax.random.split(jax.random.key(4), 5))

    def act_recording(state, xs):
        actions, step_key = _act(state, xs)
        return actions, step_key, {"parity": state % 2, "index": xs[0]}

    _, plain = unroll(world, _act, s0, keys)
    _, out = jax.jit(unroll, static_argnums=(1,))(world, act_recording, s0, keys)
    assert plain.aux is None
    np.testing.assert_array_equal(out.aux["index"], np.arange(5))
    np.testing.assert_array_equal(out.aux["parity"], np.asarray(out.states) % 2)
    np.testing.assert_array_equal(out.next_states, plain.next_states)  # recording changes nothing else
    with pytest.raises(ValueError, match="act must return"):
        unroll(world, lambda s, k: (*act_recording(s, k), None), s0, keys)
