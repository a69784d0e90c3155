"""Whole episodes as one program (bench.batched) against the serial runner (bench.runner), on a random
stochastic tabular world (cheap to compile: every protocol detail) and on the toy world (real dot
products and reductions, where XLA's kernel choice could change the last bits). Records must be equal
field for field, floats included (``==``, no tolerance): same keys, same episodes. Then the batched
path through run_experiment: same records as a serial run, latency from the serial subset only,
resume switching between serial and batched, and the driver's check that catches a batched episode
that differs from its serial record."""
import json
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import bench.batched as batched
import bench.executors as executors
from bench.executors import Execution
from bench.experiment import Experiment
from bench.report import build_report
from bench.methods import MethodSpec, make_planner
from bench.profiles import Profile
from bench.runner import episode_keys, run_episode
from bench.store import RunStore
from policies.tabular import TabularPolicy
from worldmodels.clone import clonable, planner_world
from tests.helpers.runs import load, run
from worldmodels.discrete import TabularWorld

STEPS = 10


def random_world(seed=0, states=5, slots=2, bins=2):
    """A stochastic tabular world: random transition rows, random policy logits, state 4 = success."""
    rng = np.random.default_rng(seed)
    chunks = bins ** slots
    t = rng.dirichlet(np.ones(states) * 0.7, size=(states, chunks))
    world = TabularWorld.from_probs(t, success_states=np.arange(states) == states - 1, num_bins=bins)
    return world, TabularPolicy(jnp.asarray(rng.normal(size=(states, slots, bins)) * 1.5, jnp.float32))


METHODS = (MethodSpec.decoding("baseline", 0.6),
           MethodSpec.mh("mh", horizon=4, block_size=2, num_steps=3, alpha=2.5, temperature=0.6),
           MethodSpec.power_smc("psmc", num_particles=8, horizon=4, alpha=2.5, ess_threshold=0.9,
                                ramp_chunks=2, resample_every=1))
PROFILE = Profile(name="tiny", episodes=12, replan_every=3, note="tiny test scale", methods=METHODS)


def serial_records(spec, env, model, policy, keys, replan):
    out = []
    for k in keys:
        r = run_episode(make_planner(spec), env, policy, k, replan_every=replan, episode_steps=STEPS,
                        model_world=model)
        r["wall_s"] = None
        out.append(r)
    return out


@pytest.mark.parametrize("method", ["baseline", "mh", "psmc"])
def test_batched_episodes_equal_the_serial_runner_bit_for_bit(method):
    """replan_every=3 with plans of 4 chunks: blocks of 3 and a last block of 1 (10 = 3 * 3 + 1),
    a batch of 3 episodes padded to 4 (the batch size every test here uses: one compile per method)."""
    world, policy = random_world()
    env = clonable(world)
    model = planner_world(env, "clone")
    spec = PROFILE.method(method)
    keys = [episode_keys(7, "tabular", e, STEPS) for e in range(3)]
    records, timing = batched.run_batch(spec, env, policy, keys, replan_every=3, episode_steps=STEPS,
                                        model_world=model, batch_size=4)
    assert records == serial_records(spec, env, model, policy, keys, 3)
    assert timing["batch_size"] == 4 and timing["episodes"] == 3
    assert records[0]["num_plans"] == (10 if method == "baseline" else 4)
    assert len({tuple(r["success"]) for r in records}) > 1  # the keys matter: episodes differ


def test_vmap_mode_with_the_resampled_world_model():
    """vmap mode (one vectorised program) under the resampled planner model (noise from the planner's
    keys): the same protocol, so the same episodes. Only success flags are compared: vmap may change
    the last bits of float diagnostics (bench.batched); on this tabular world no near-tie flips a draw."""
    world, policy = random_world(seed=3)
    env = clonable(world)
    model = planner_world(env, "resampled")
    spec = PROFILE.method("psmc")
    keys = [episode_keys(1, "tabular", e, STEPS) for e in range(4)]
    reference = serial_records(spec, env, model, policy, keys, 4)
    vmapped, timing = batched.run_batch(spec, env, policy, keys, replan_every=4, episode_steps=STEPS,
                                        model_world=model, mode="vmap")
    assert timing["mode"] == "vmap"
    assert [r["success"] for r in vmapped] == [r["success"] for r in reference]
    assert len({tuple(r["success"]) for r in reference}) > 1


def test_batch_input_errors():
    world, policy = random_world()
    env = clonable(world)
    keys = [episode_keys(0, "tabular", 0, STEPS)]
    with pytest.raises(ValueError, match="mode"):
        batched.run_batch(PROFILE.method("psmc"), env, policy, keys, replan_every=3, episode_steps=STEPS, mode="pmap")
    with pytest.raises(ValueError, match="replan_every"):
        batched.run_batch(PROFILE.method("psmc"), env, policy, keys, replan_every=5, episode_steps=STEPS)
    with pytest.raises(ValueError, match="size"):
        batched.stack_keys(keys * 3, size=2)
    with pytest.raises(ValueError, match="fewer than episode_steps"):
        batched.run_batch(PROFILE.method("baseline"), env, policy, keys, replan_every=1, episode_steps=STEPS + 1)
    with pytest.raises(ValueError, match="batch_episodes"):
        Execution(batch_episodes=0)


@pytest.mark.slow
def test_toy_world_psmc_batched_equals_serial_bit_for_bit():
    """The toy world with the BC head's architecture (random weights: no training here): MLP dot
    products, logsumexp over 256 bins, resampling. Map mode keeps the serial shapes; ESS diagnostics
    compared with ==."""
    import jax

    from policies import mlp
    from policies.binned import BinnedChunkPolicy
    from worldmodels import toy

    policy = BinnedChunkPolicy(mlp.init(jax.random.PRNGKey(0), mlp.MLPConfig()), -jnp.ones(3), jnp.ones(3))
    env = clonable(toy.make_world("mid_episode_reposition"))
    spec = MethodSpec.power_smc("psmc", num_particles=8, horizon=2, alpha=2.5, ess_threshold=0.9,
                                ramp_chunks=2, resample_every=1)
    keys = [episode_keys(0, "mid_episode_reposition", e, 10) for e in range(3)]
    records, _ = batched.run_batch(spec, env, policy, keys, replan_every=2, episode_steps=80, model_world=env)
    reference = []
    for k in keys:
        r = run_episode(make_planner(spec), env, policy, k, replan_every=2, episode_steps=80, model_world=env)
        r["wall_s"] = None
        reference.append(r)
    assert records == reference
    assert len({r["diagnostics"]["ess_min_frac"] for r in records}) == 3


# -- through run_experiment ------------------------------------------------------------------------

def make_experiment(execution=None, episodes=12):
    world, policy = random_world()
    return Experiment(run="tabular", profile=PROFILE, methods=("baseline", "mh", "psmc"), settings=("a", "b"),
                      axes={"training": ["a"], "shift": ["b"]}, episodes=episodes, seed=0, replan_every=3,
                      world_for_setting=lambda s: world, policy=policy, world_info={"name": "random", "chunk_len": 1},
                      policy_info={"name": "tabular"}, episode_steps=STEPS, chunk_len=1, execution=execution)


FIELDS = ("success", "num_plans", "diagnostics")


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run(make_experiment(), out)
    return load(str(out))


def test_batched_experiment_equals_serial_and_latency_comes_from_the_subset(serial_run, tmp_path):
    exp = make_experiment(Execution(batch_episodes=4, latency_episodes=3))
    stats = run(exp, tmp_path)
    assert stats["written"] == 2 * 3 * 12
    # episodes 3..11 make batches of 4, 4, 1 per (setting, method): the last one re-checks episode 0
    assert stats["batch_checks"] == {"identical": 6, "different": []}
    got = load(str(tmp_path))
    assert set(got) == set(serial_run)
    for key, r in got.items():
        assert all(r[f] == serial_run[key][f] for f in FIELDS), key
        if key[2] < 3:
            assert r["wall_s"] > 0 and "batch" not in r
        else:
            assert r["wall_s"] is None and r["batch"]["size"] == 4 and r["batch"]["mode"] == "map"
    md = build_report(exp, RunStore.open_readonly(str(tmp_path)), num_resamples=100, make_plot=False)
    assert "Latency comes from the serially run episodes only (6 per method" in md
    assert "### Execution: serial latency subset vs batched episodes" in md
    assert "| psmc | 6 |" in md
    summary = json.load(open(tmp_path / "summary.json"))
    assert summary["timing"]["psmc"]["batched_episodes"] == 18
    assert summary["settings"]["a"]["psmc"]["latency"]["value"] > 0


def test_resume_switches_between_serial_and_batched(serial_run, tmp_path):
    run(make_experiment(), tmp_path, stop_after=10)                                   # serial, killed
    stats = run(make_experiment(Execution(batch_episodes=4, latency_episodes=2)), tmp_path, resume=True,
                stop_after=30)                                                        # batched, killed
    assert (stats["written"], stats["skipped"]) == (30, 10)
    stats = run(make_experiment(), tmp_path, resume=True)                             # serial again
    assert (stats["written"], stats["skipped"]) == (72 - 40, 40)
    got = load(str(tmp_path))
    assert set(got) == set(serial_run)
    assert all(got[k][f] == serial_run[k][f] for k in got for f in FIELDS)
    assert len({r["session"] for r in got.values()}) == 3


def test_no_latency_without_serial_episodes(tmp_path):
    exp = make_experiment(Execution(batch_episodes=4, latency_episodes=0), episodes=4)
    stats = run(exp, tmp_path)
    assert stats["batch_checks"] == {"identical": 0, "different": []}
    md = build_report(exp, RunStore.open_readonly(str(tmp_path)), num_resamples=50, make_plot=False)
    latency_row = [line for line in md.splitlines() if "Latency" in line and "|" in line][0]
    assert latency_row.count("—") == 3


def test_the_driver_reports_a_batched_episode_that_differs_from_its_serial_record(tmp_path, monkeypatch):
    """Plant the bug the check exists for: a batch program whose episodes differ from the serial ones."""
    real = batched.run_batch

    def wrong_batch(*args, **kwargs):
        records, timing = real(*args, **kwargs)
        for r in records:
            r["success"] = [1 - s for s in r["success"]]
        return records, timing

    monkeypatch.setattr(executors, "run_batch", wrong_batch)  # where the driver looks it up
    exp = make_experiment(Execution(batch_episodes=4, latency_episodes=1), episodes=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        stats = run(exp, tmp_path)
    assert len(stats["batch_checks"]["different"]) == 6
    assert stats["batch_checks"]["different"][0]["fields"] == ["success"]
    assert any("differs from its serial record" in str(w.message) for w in caught)
