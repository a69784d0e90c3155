"""The Ray executor (bench.executors.RayUnitExecutor) on the run's local Ray cluster of 2 CPUs (the session
fixture ``ray_cluster`` of tests/conftest.py: start-up costs seconds). The work units run in real Ray
worker processes; the driver writes into the same run folder as a local run. Checked: the records equal
a local run's, a worker killed with SIGKILL loses only its unfinished unit (which Ray runs again, once),
an exception inside a unit is not retried and names the unit, batched units run on the workers too, and
an address where no cluster listens is refused within seconds, named."""
import os
import shutil
import signal
import subprocess
import sys
import tempfile

import jax.numpy as jnp
import numpy as np
import pytest

from bench.executors import Execution
from bench.experiment import Experiment
from bench.methods import MethodSpec
from bench.profiles import Profile
from policies.tabular import TabularPolicy
from tests.helpers.paths import ROOT
from tests.helpers.runs import load, run
from worldmodels.discrete import TabularWorld
from worldmodels.ray_cluster import ensure_ray


STEPS = 10
PROFILE = Profile(name="tiny", episodes=8, replan_every=2, note="tiny test scale",
                  methods=(MethodSpec.decoding("baseline", 0.6),
                           MethodSpec.power_smc("psmc", num_particles=4, horizon=2, alpha=2.5, ess_threshold=0.9,
                                                ramp_chunks=1, resample_every=1)))
FIELDS = ("success", "num_plans", "diagnostics")


@pytest.fixture(scope="module", autouse=True)
def cluster(ray_cluster):
    # the worlds below are closures of this test module, which the workers cannot import: send them by value
    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray_cluster.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def random_world(seed=0, states=5):
    rng = np.random.default_rng(seed)
    t = rng.dirichlet(np.ones(states) * 0.7, size=(states, 4))
    world = TabularWorld.from_probs(t, success_states=np.arange(states) == states - 1, num_bins=2)
    return world, TabularPolicy(jnp.asarray(rng.normal(size=(states, 2, 2)) * 1.5, jnp.float32))


def logged_world(log_dir, kill_setting=None, fail_setting=None):
    """world_for_setting that appends (setting, pid) to a log per call (one call per work unit), and
    SIGKILLs its own worker process the first time it builds ``kill_setting`` / raises for ``fail_setting``."""
    world, _ = random_world()

    def world_for_setting(setting):
        with open(os.path.join(log_dir, "calls.log"), "a") as f:
            f.write(f"{setting} {os.getpid()}\n")
        marker = os.path.join(log_dir, "killed")
        if setting == kill_setting and not os.path.exists(marker):
            with open(marker, "w") as f:
                f.write(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        if setting == fail_setting:
            raise ValueError(f"no world for {setting!r} (a deterministic error)")
        return world

    return world_for_setting


def make_experiment(world_for_setting, execution=None, episodes=8):
    _, policy = random_world()
    return Experiment(run="tabular", profile=PROFILE, methods=("baseline", "psmc"), settings=("a", "b"),
                      axes={"training": ["a"], "shift": ["b"]}, episodes=episodes, seed=0, replan_every=2,
                      world_for_setting=world_for_setting, policy=policy, world_info={"name": "random"},
                      policy_info={"name": "tabular"}, episode_steps=STEPS, chunk_len=1, execution=execution)


def calls(log_dir):
    with open(os.path.join(log_dir, "calls.log")) as f:
        return [line.split() for line in f]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    run(make_experiment(random_world_for_setting), out)
    return load(str(out))


def random_world_for_setting(setting, _world=random_world()[0]):
    return _world


def test_a_killed_worker_loses_only_its_unfinished_unit(local_run, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    exp = make_experiment(logged_world(str(logs), kill_setting="b"),
                          Execution(executor="ray", shard_episodes=4, max_retries=2))
    stats = run(exp, tmp_path / "run")
    assert stats["written"] == 2 * 2 * 8
    got = load(str(tmp_path / "run"))
    assert set(got) == set(local_run)
    assert all(got[k][f] == local_run[k][f] for k in got for f in FIELDS)  # the same episodes as locally
    assert all(r["wall_s"] > 0 and ":" in r["worker"] for r in got.values())
    log = calls(str(logs))
    # 4 units (2 settings x 2 shards of 4 episodes); the first "b" unit died at its start and ran again
    assert len(log) == 5 and sum(s == "b" for s, _ in log) == 3
    killed_pid = next(pid for s, pid in log if s == "b")
    # nothing of setting "b" comes from the dead worker (units it finished before, of "a", are kept)
    assert all(r["worker"].split(":")[1] != killed_pid for r in got.values() if r["setting"] == "b")
    assert os.path.exists(logs / "killed")


def test_ray_batched_units_and_resume_from_a_local_run(local_run, tmp_path):
    """Half the run locally (serial), the rest on Ray as batches of 4 with a serial latency subset."""
    out = tmp_path / "run"
    run(make_experiment(random_world_for_setting), out, stop_after=6)
    exp = make_experiment(random_world_for_setting, Execution(executor="ray", batch_episodes=4, latency_episodes=2))
    stats = run(exp, out, resume=True)
    assert (stats["written"], stats["skipped"]) == (32 - 6, 6)
    got = load(str(out))
    assert all(got[k][f] == local_run[k][f] for k in local_run for f in FIELDS)
    assert any(r.get("batch") for r in got.values()) and stats["batch_checks"]["different"] == []


def test_an_exception_in_a_unit_is_not_retried(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    exp = make_experiment(logged_world(str(logs), fail_setting="b"), Execution(executor="ray", max_retries=3),
                          episodes=2)
    with pytest.raises(RuntimeError, match=r"serial unit b / baseline,psmc / episodes 0..1 failed in a Ray worker"):
        run(exp, tmp_path / "run")
    assert sum(s == "b" for s, _ in calls(str(logs))) == 1


@pytest.mark.parametrize("option, env, named", [(["--ray-address", "127.0.0.1:1"], {}, "ray_address"),
                                               ([], {"RAY_ADDRESS": "127.0.0.1:1"}, "RAY_ADDRESS")])
def test_an_address_where_no_cluster_listens_fails_fast_and_names_it(option, env, named, tmp_path):
    """``ray.init(address=...)`` alone retries such an address (given, or in RAY_ADDRESS, which ray.init reads) for
    minutes; the probe refuses it at once (4 s for the whole command on a quiet machine, most of it imports), before
    the policy is trained: here the trained policy with an empty cache, which the refusal leaves empty (the probe
    in the executor alone refused it only after a 35-s training, and after the Meta-World policy's 15 minutes). The
    subprocess's 60-s limit tells the probe from none without timing the refusal itself (planted: no probe ->
    TimeoutExpired; the executor's probe alone -> a trained policy in the cache, or TimeoutExpired under load)."""
    cache = tmp_path / "policies"
    argv = [sys.executable, "-m", "bench", "toy", "--profile", "smoke", "--settings", "training", "--episodes", "1",
            "--methods", "baseline", "--policy-cache", str(cache), "--executor", "ray", *option,
            "--out", str(tmp_path / "run"), "--no-progress", "--no-plot"]
    res = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60, env={**os.environ, **env})
    assert res.returncode == 2, res.stderr[-2000:]
    assert f"{named}: no Ray cluster answers at '127.0.0.1:1'" in res.stderr, res.stderr[-2000:]
    assert not cache.exists() or not any(cache.iterdir())
    assert not (tmp_path / "run" / "episodes").exists() or not any((tmp_path / "run" / "episodes").iterdir())


def test_auto_uses_the_cluster_initialised_in_this_process(ray_cluster, no_other_ray_cluster):
    """``ensure_ray`` uses a cluster already initialised in this process before it looks up the one to join: "auto"
    may find no head on this machine (a cluster initialised through Ray Client; here the lookup is made to find
    none), and the lookup first was a ConnectionError there (planted: lookup before the check -> ConnectionError)."""
    ray, started = ensure_ray("auto")
    assert ray is ray_cluster and ray.is_initialized() and not started


@pytest.mark.parametrize("address", [None, "local"])
def test_a_cluster_without_a_cpu_is_refused_at_once_naming_it(address):
    """Units are tasks of 1 CPU: on a cluster with none (a head started with --num-cpus=0, no node joined)
    they waited for ever; the executor refuses it when it starts, naming the shortfall, and shuts down the
    cluster it started (a subprocess: its own local cluster of 0 CPUs beside the run's). ``address="local"`` starts
    one too, with ``num_cpus`` (planted: num_cpus dropped for it -> the cluster has this machine's CPUs and no
    error; counted as joined -> left running). Beside the address file of a dead ``ray start`` head, which
    ``ray.init()`` alone joins and retries for minutes (planted: address None passed on -> Ray joins it, and refuses
    num_cpus there)."""
    code = ("import ray\nfrom bench.executors import RayUnitExecutor, ClusterTooSmallError\n"
            f"try:\n    RayUnitExecutor({address!r}, num_cpus=0)\n"
            "except ClusterTooSmallError as err:\n    print(err)\n    print('still initialised:', ray.is_initialized())")
    ray_tmp = tempfile.mkdtemp(prefix="ray")  # short: Ray's unix socket paths live below it
    try:
        os.makedirs(os.path.join(ray_tmp, "ray"))
        with open(os.path.join(ray_tmp, "ray", "ray_current_cluster"), "w") as f:
            f.write("127.0.0.1:1")  # what a `ray start` head killed without `ray stop` leaves
        res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                             env={**os.environ, "RAY_TMPDIR": ray_tmp})
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "the Ray cluster cannot hold 1 unit tasks: 1 x 1 CPU > the cluster's 0" in res.stdout, res.stderr[-2000:]
    assert "still initialised: False" in res.stdout
