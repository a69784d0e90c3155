"""Randomness that lives in the state (worldmodels.clone): in a clone an executed plan unfolds as
imagined, bit for bit; in the resampled model it does not; the environment's noise does not depend
on the actions (common random numbers); the benchmark records and checks the world model."""
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bench.__main__ as cli
import psmc
from bench.store import ConfigMismatchError, RunStore
from policies import mlp
from policies.binned import BinnedChunkPolicy
from policies.tabular import TabularPolicy
from worldmodels import toy
from worldmodels.clone import ClonableWorld, CloneState, ResampledWorld, clonable, planner_world
from worldmodels.discrete import TabularWorld

CONFIG = psmc.PowerSMCConfig(num_particles=8, horizon=10, alpha=2.5, ess_threshold=0.999, ramp_chunks=7,
                             resample_every=2)  # kappa near 1: resamples at every check


def toy_setup(setting="mid_episode_reposition", **physics):
    env = ClonableWorld(toy.make_world(setting, **physics))
    params = mlp.init(jax.random.PRNGKey(3), mlp.MLPConfig())
    policy = BinnedChunkPolicy(params, -jnp.ones(3, jnp.float32), jnp.ones(3, jnp.float32))
    return env, policy, jax.jit(env.reset)(jax.random.PRNGKey(7))


def tabular_setup():
    """4 states, 2 chunks (J=1, B=2), every transition random: the noise decides the next state."""
    rng = np.random.default_rng(0)
    t = rng.dirichlet(np.ones(4), size=(4, 2))
    world = TabularWorld.from_probs(t, success_states=np.array([False, False, False, True]), num_bins=2)
    policy = TabularPolicy(jnp.asarray(rng.normal(size=(4, 1, 2)), jnp.float32))
    env = ClonableWorld(world)
    return env, policy, env.reset(jax.random.PRNGKey(1))


def execute(env, policy, state, plan):
    """Runs the chunks of ``plan`` int32[P, J] in the environment, one unbatched jitted step each, with
    keys that differ from anything the planner used (the clone must ignore them)."""
    step = jax.jit(lambda s, tokens, key: env.step(s, policy.decode(tokens), key)[0])
    for m, tokens in enumerate(np.asarray(plan)):
        state = step(state, tokens, jax.random.PRNGKey(10_000 + m))
    return state


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


@pytest.mark.parametrize("setup", [toy_setup, tabular_setup], ids=["toy", "tabular"])
def test_clone_executed_plan_reaches_the_imagined_final_state_bit_for_bit(setup):
    env, policy, state0 = setup()
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(2), policy, planner_world(env, "clone"), state0, CONFIG)
    assert bool(jnp.any(out.resampled[:-1])), "the example should resample before the last chunk"
    for i in range(CONFIG.num_particles):  # every terminal particle, not only the selected one
        imagined = jax.tree_util.tree_map(lambda x: x[i], out.final_states)
        assert leaves_equal(execute(env, policy, state0, out.tokens[i]), imagined), f"particle {i}"
    chosen = int(psmc.select_index(jax.random.PRNGKey(5), out))
    assert leaves_equal(execute(env, policy, state0, psmc.select_plan(jax.random.PRNGKey(5), out)),
                        jax.tree_util.tree_map(lambda x: x[chosen], out.final_states))


@pytest.mark.parametrize("setup", [toy_setup, tabular_setup], ids=["toy", "tabular"])
def test_resampled_model_imagines_other_noise(setup):
    env, policy, state0 = setup()
    out = jax.jit(psmc.power_smc)(jax.random.PRNGKey(2), policy, planner_world(env, "resampled"), state0, CONFIG)
    differ = [not leaves_equal(execute(env, policy, state0, out.tokens[i]).inner,
                               jax.tree_util.tree_map(lambda x: x[i], out.final_states).inner)
              for i in range(CONFIG.num_particles)]
    assert sum(differ) >= CONFIG.num_particles // 2, differ
    # the carried stream passes through the resampled model untouched
    assert np.array_equal(np.asarray(out.final_states.rng[0]), np.asarray(state0.rng))
    # its noise is the planner's key: exactly the bare world stepped with that key
    model = planner_world(env, "resampled")
    actions = policy.decode(out.tokens[0, 0])
    for k in (jax.random.PRNGKey(11), jax.random.PRNGKey(12)):
        assert leaves_equal(model.step(state0, actions, k)[0].inner, env.world.step(state0.inner, actions, k)[0])


def test_environment_noise_is_common_to_every_action_sequence():
    """Two different action sequences from the same reset key realise the same motion noise at every
    step and the same reposition target (what two methods in one episode see), and the ``key``
    argument of the clone's step changes nothing."""
    env, _, state0 = toy_setup("mid_episode_reposition", sigma_motion=0.01)
    world = env.world
    step = jax.jit(env.step)
    a = jnp.zeros((8, 3)).at[:, 0].set(0.3)
    b = jnp.zeros((8, 3)).at[:, 1].set(0.5)  # both stay inside the table: no clipping
    sa, ia = step(state0, a, jax.random.PRNGKey(1))
    sb, ib = step(state0, b, jax.random.PRNGKey(2))
    sa2, _ = step(state0, a, jax.random.PRNGKey(3))
    assert leaves_equal(sa, sa2)
    assert np.array_equal(np.asarray(sa.rng), np.asarray(sb.rng))
    # step by step: noise eps = (g' - g - v_max a) / sigma, identical for both sequences
    one = jax.jit(world.step_once)
    keys = jax.random.split(jax.random.split(jax.random.wrap_key_data(state0.rng))[0], 8)
    ga, gb = state0.inner, state0.inner
    eps = []
    for t in range(8):
        na, _, _ = one(ga, a[t], keys[t])
        nb, _, _ = one(gb, b[t], keys[t])
        eps.append(((na.gripper - ga.gripper - world.v_max * a[t, :2]) / world.sigma_motion,
                    (nb.gripper - gb.gripper - world.v_max * b[t, :2]) / world.sigma_motion))
        ga, gb = na, nb
    assert leaves_equal(ga, sa.inner) and leaves_equal(gb, sb.inner)
    for ea, eb in eps:
        np.testing.assert_allclose(np.asarray(ea), np.asarray(eb), atol=2e-3)
    assert np.abs(np.asarray([e[0] for e in eps])).max() > 0.1  # there is noise to share
    target = int(state0.inner.target_obj)
    np.testing.assert_array_equal(np.asarray(sa.inner.obj_pos[target]) - 0, np.asarray(sb.inner.obj_pos[target]))


def test_wrappers_forward_sizes_and_refuse_unknown_models():
    env = clonable(toy.make_world("training"))
    assert clonable(env) is env
    for not_a_world in (None, toy.make_world):  # refused by name, not an AttributeError at the first step
        with pytest.raises(ValueError, match="world must implement observe and step"):
            clonable(not_a_world)
    assert (env.chunk_len, env.episode_steps, env.num_chunks) == (8, 80, 10)
    assert isinstance(planner_world(env, "resampled"), ResampledWorld)
    assert planner_world(env, "resampled").episode_steps == 80
    with pytest.raises(AttributeError):
        env.no_such_attribute
    with pytest.raises(ValueError, match="world_model"):
        planner_world(env, "oracle")
    with pytest.raises(ValueError, match="learned"):
        planner_world(env, "learned")
    for world in (env, planner_world(env, "resampled")):  # a gym-style reset(0): refused by name
        with pytest.raises(ValueError, match="key must be one PRNG key"):
            world.reset(0)
    state = env.reset(jax.random.PRNGKey(0))
    assert isinstance(state, CloneState) and state.rng.dtype == jnp.uint32
    typed = env.attach(state.inner, jax.random.key(3))
    assert typed.rng.shape == (2,)


class PointWorld(NamedTuple):
    """The README's user world: observe and step, no reset (the WorldModel protocol asks for no more)."""

    def observe(self, state):
        return jnp.concatenate([state, jnp.ones(1)])

    def step(self, state, actions, key):
        return state + jnp.sum(actions + 0.05 * jax.random.normal(key, actions.shape), 0), {}


class LinearPolicy(NamedTuple):
    w: jax.Array

    def logits(self, obs):
        return (obs @ self.w).reshape(4, 16)

    def decode(self, tokens):
        return (tokens / 7.5 - 1.0).reshape(2, 2)


def test_a_world_without_reset_is_made_clonable_and_planned_from_an_attached_state():
    # clonable() refused it ("world must implement reset, observe and step"), though attach needs no reset
    env = clonable(PointWorld())
    state0 = env.attach(jnp.array([0.5, -0.3]), jax.random.key(7))
    policy = LinearPolicy(jax.random.normal(jax.random.PRNGKey(0), (3, 64)))
    out = jax.jit(psmc.power_smc)(jax.random.key(1), policy, env, state0,
                                  psmc.PowerSMCConfig(num_particles=8, horizon=3))
    state = state0
    for tokens in out.tokens[0]:  # the executed plan unfolds as imagined: the clone's noise is in its state
        state, _ = env.step(state, policy.decode(tokens), jax.random.key(99))
    np.testing.assert_allclose(state.inner, out.final_states.inner[0], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match=r"world.reset: PointWorld has no reset\(key\); attach"):
        env.reset(jax.random.key(0))


def test_cli_world_model_axis(tmp_path, capsys):
    out = str(tmp_path / "run")
    argv = ["toy", "--profile", "smoke", "--settings", "training", "--episodes", "1", "--methods", "baseline",
            "--policy-init", "random", "--out", out, "--no-progress", "--no-plot", "--bootstrap", "20"]
    with pytest.raises(SystemExit) as err:
        cli.main([*argv, "--world-model", "oracle"])
    assert err.value.code == 2 and "--world-model" in capsys.readouterr().err
    assert cli.main([*argv, "--world-model", "resampled"]) == 0
    md = capsys.readouterr().out
    assert "world model resampled" in md and "`resampled`" in md
    assert json.load(open(f"{out}/config.json"))["world_model"] == "resampled"
    assert json.load(open(f"{out}/summary.json"))["world_model"] == "resampled"
    assert cli.main([*argv, "--resume"]) == 2  # default clone != resampled in the folder
    assert "world_model: 'resampled' in the folder != 'clone' now" in capsys.readouterr().err
    # --report-only without --episodes reports every episode on disk, not the default profile's 32
    assert cli.main([*argv[:6], "33", *argv[7:], "--world-model", "resampled", "--resume"]) == 0
    capsys.readouterr()
    assert cli.main(["toy", "--settings", "training", "--methods", "baseline", "--out", out, "--report-only",
                     "--no-plot", "--bootstrap", "20"]) == 0
    assert "Episodes per setting and method: 33." in capsys.readouterr().out
    with pytest.raises(ConfigMismatchError, match="world_model"):
        RunStore.open(out, {**json.load(open(f"{out}/config.json")), "world_model": "clone"}, resume=True)
