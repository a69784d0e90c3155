"""The closed-loop runner and the resumable experiment on the real tabular world (worldmodels.discrete,
policies.tabular) with the real psmc planners: the protocol (plans executed, replanning interval,
common random numbers), a method comparison whose outcome the future correction decides, and
resume after a simulated kill that loses and repeats nothing."""
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from bench.experiment import Experiment, run_config, run_experiment
from bench.report import build_report, machine_line
from bench.methods import MethodSpec, make_planner
from bench.metrics import episode_arrays
from bench.profiles import Profile
from bench.runner import episode_keys, run_episode
from bench.store import ConfigMismatchError, RunStore
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld

STEPS = 10  # one low-level step per chunk in the tabular world; 10 chunks = the planning horizon


def future_matters_world():
    """State 0: the policy mildly prefers chunk 0 (-> state 1, a diffuse policy, absorbing) over
    chunk 1 (-> state 2, a confident policy, absorbing). Success = being in state 2. The policy-only
    power target over P=10 chunks puts almost all mass on chunk 1 (the future correction of A.1:
    (0.956 / 0.354)^9 in favour of state 2), low-temperature decoding prefers chunk 0 (at T=0.25,
    p(chunk 1) = 1 / (1 + e^1.6) = 0.17; at T=0.6, 0.34)."""
    logits = jnp.array([[[0.4, 0.0]], [[0.0, 0.0]], [[4.0, 0.0]]], jnp.float32)
    t = np.zeros((3, 2, 3))
    t[0, 0, 1] = t[0, 1, 2] = 1.0
    t[1, :, 1] = t[2, :, 2] = 1.0
    world = TabularWorld.from_probs(t, success_states=np.array([False, False, True]), num_bins=2)
    return world, TabularPolicy(logits)


PROFILE = Profile(
    name="tiny", episodes=16, replan_every=10, note="tiny test scale",
    methods=(MethodSpec.decoding("baseline", 0.6), MethodSpec.decoding("lt0.25", 0.25),
             MethodSpec.mh("mh", horizon=10, block_size=10, num_steps=8, alpha=2.5, temperature=0.6),
             MethodSpec.power_smc("psmc", num_particles=16, horizon=10, alpha=2.5, ess_threshold=0.5,
                                  ramp_chunks=7, resample_every=2)),
)


def make_experiment(episodes=16, methods=("baseline", "lt0.25", "psmc"), settings=("training", "shifted"), seed=0):
    world, policy = future_matters_world()
    return Experiment(run="tabular", profile=PROFILE, methods=methods, settings=settings,
                      axes={"training": ["training"], "shift": ["shifted"]}, episodes=episodes, seed=seed,
                      replan_every=10, world_for_setting=lambda s: world, policy=policy,
                      world_info={"name": "future_matters", "chunk_len": 1}, policy_info={"name": "tabular"},
                      episode_steps=STEPS, chunk_len=1)


def run_all(exp, out, resume=False, **kw):
    with RunStore.open(str(out), run_config(exp), resume=resume) as store:
        stats = run_experiment(exp, store, progress=False, log=lambda s: None, **kw)
    return stats


def records(out):
    found = {}
    for root, _, names in os.walk(os.path.join(out, "episodes")):
        for n in names:
            r = json.load(open(os.path.join(root, n)))
            key = (r["setting"], r["method"], r["episode"])
            assert key not in found
            found[key] = r
    return found


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    exp = make_experiment()
    stats = run_all(exp, out)
    return exp, str(out), stats


def test_psmc_follows_the_future_correction_decoding_does_not(full_run):
    exp, out, stats = full_run
    assert stats["written"] == 2 * 3 * 16
    recs = records(out)
    rate = {m: np.mean([episode_arrays([r])["success_once"][0] for k, r in recs.items() if k[1] == m])
            for m in exp.methods}
    # Expected: psmc ~1.0 (16 particles, resampling twice collapses onto chunk 1), lt0.25 0.17,
    # baseline 0.34 (32 episodes each). Binomial(32, 0.34) exceeds 0.6 with prob < 1e-3; keys are fixed.
    assert rate["psmc"] >= 0.9
    assert rate["lt0.25"] <= 0.5 and rate["baseline"] <= 0.6
    assert rate["lt0.25"] < rate["psmc"]


def test_report_files_and_header(full_run):
    exp, out, _ = full_run
    store = RunStore.open_readonly(out)
    md = build_report(exp, store, num_resamples=200, make_plot=True)
    for name in ("results.md", "summary.json", "summary.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    assert "never succeeds counts the full horizon (10)" in md
    assert "replan every 10 chunks" in md and "tiny test scale" in md
    assert "- psmc: " in md and "resamplings per plan" in md and "plans per episode 1" in md
    assert "- baseline: plans per episode 10" in md
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["settings"]["training"]["baseline"]["latency"]["value"] == 1.0


def test_plans_are_executed_and_replanning_interval():
    world, policy = future_matters_world()
    keys = episode_keys(0, "training", 0, STEPS)
    psmc_planner = make_planner(PROFILE.method("psmc"))
    once = run_episode(psmc_planner, world, policy, keys, replan_every=10, episode_steps=STEPS)
    every3 = run_episode(psmc_planner, world, policy, keys, replan_every=3, episode_steps=STEPS)
    decode = run_episode(make_planner(PROFILE.method("baseline")), world, policy, keys, replan_every=10,
                         episode_steps=STEPS)
    assert (once["num_plans"], every3["num_plans"], decode["num_plans"]) == (1, 4, 10)
    assert len(once["success"]) == STEPS
    assert 0.0 <= once["diagnostics"]["ess_min_frac"] <= 1.0
    with pytest.raises(ValueError, match="replan_every"):
        make_experiment().__class__(**{**make_experiment().__dict__, "replan_every": 11})


def test_common_random_numbers():
    a = episode_keys(3, "training", 5, 10)
    b = episode_keys(3, "training", 5, 10)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a.reset, episode_keys(3, "training", 6, 10).reset)
    assert not np.array_equal(a.env, episode_keys(3, "shifted", 5, 10).env)


def test_resume_after_a_crash_loses_nothing_and_repeats_nothing(full_run, tmp_path):
    exp, full_out, _ = full_run
    reference = records(full_out)
    out = tmp_path / "killed"

    def crash_after_seven(record, count=[0]):
        count[0] += 1
        if count[0] == 7:
            raise KeyboardInterrupt  # what Ctrl-C / a kill between two episodes looks like

    with pytest.raises(KeyboardInterrupt):
        run_all(exp, out, on_episode=crash_after_seven)
    first = records(str(out))
    assert len(first) == 7
    assert not os.path.exists(out / ".lock")  # released even on a crash
    stats = run_all(exp, out, resume=True, stop_after=20)  # a second interruption, clean this time
    assert (stats["written"], stats["skipped"]) == (20, 7)
    stats = run_all(exp, out, resume=True)
    assert (stats["written"], stats["skipped"]) == (len(reference) - 27, 27)
    final = records(str(out))
    assert set(final) == set(reference)
    for key, r in first.items():  # the first session's episodes were kept, not rerun
        assert final[key]["session"] == r["session"]
    sessions = {r["session"] for r in final.values()}
    assert len(sessions) == 3
    # each episode's outcome does not depend on where the run was interrupted
    assert all(final[k]["success"] == first[k]["success"] for k in first)
    # nothing left to do: a further resume runs nothing
    assert run_all(exp, out, resume=True)["written"] == 0


def test_resume_may_extend_the_selection_but_not_change_the_config(full_run, tmp_path):
    out = tmp_path / "grow"
    run_all(make_experiment(episodes=2, methods=("baseline",), settings=("training",)), out)
    stats = run_all(make_experiment(episodes=3, methods=("baseline", "psmc"), settings=("training",)), out, resume=True)
    assert (stats["written"], stats["skipped"]) == (4, 2)
    with pytest.raises(ConfigMismatchError, match="seed"):
        run_all(make_experiment(episodes=3, seed=1), out, resume=True)


def test_method_order_is_a_reproducible_permutation_with_varied_predecessors():
    from bench.episodes import episode_order

    methods = ("baseline", "lt0.4", "lt0.25", "mh", "psmc")
    orders = [episode_order(methods, 0, "training", e) for e in range(200)]
    assert all(sorted(o) == sorted(methods) for o in orders)
    assert orders[7] == episode_order(methods, 0, "training", 7)  # a resumed run repeats it
    # the method run right before baseline (within an episode or from the previous one) varies:
    # under a fixed or rotated order it would always be the same planner
    sequence = [m for o in orders for m in o]
    before = [sequence[i - 1] for i in range(1, len(sequence)) if sequence[i] == "baseline"]
    counts = {m: before.count(m) for m in methods if m != "baseline"}
    # ~50 each of 199 (baseline after itself only across episodes); each at least 25 (> 4 sd below 50)
    assert min(counts.values()) >= 25, counts


def test_resume_runs_exactly_the_missing_episodes_of_a_cell_with_holes(tmp_path):
    """A cell whose finished episodes are not a prefix ({0, 2, 4} of 5: what units finishing out of
    order, or a corrupt file set aside, leave): a resume runs exactly {1, 3} (range(5) minus what is
    on disk, by hand), keeps the files of 0, 2 and 4 (same session), and episodes 1 and 3 get the
    outcome of an uninterrupted run (their own keys, not those of the n-th pending slot)."""
    exp = make_experiment(episodes=5, methods=("baseline",), settings=("training",))
    out = tmp_path / "holes"
    run_all(exp, out)
    first = records(str(out))  # the uninterrupted run, before the holes are made
    folder = os.path.join(out, "episodes", "training", "baseline")
    for e in (1, 3):
        os.remove(os.path.join(folder, f"{e:05d}.json"))
    stats = run_all(exp, out, resume=True)
    assert (stats["written"], stats["skipped"]) == (2, 3)
    final = records(str(out))
    assert sorted(k[2] for k in final) == [0, 1, 2, 3, 4]
    assert [e for e in range(5) if final[("training", "baseline", e)]["session"] != first[("training", "baseline", 0)]["session"]] == [1, 3]
    assert all(final[k]["success"] == first[k]["success"] for k in first)


def test_run_episode_replans_at_the_interval_and_averages_the_diagnostics():
    """A stand-in planner (no compilation) returning 3-chunk plans of chunk 0 and diagnostics d = its
    call count: with replan_every = 2 over 10 chunks it is called at chunks 0, 2, 4, 6, 8 (seen by the
    plan key it receives: keys.plan[m] of those m) and the diagnostics are the mean over the 5 plans,
    (0 + 1 + 2 + 3 + 4) / 5 = 2, by hand. Chunk 0 from state 0 leads to the absorbing failure state 1:
    no success flag, and every plan after the first starts from state 1."""
    world, policy = future_matters_world()
    keys = episode_keys(0, "training", 0, STEPS)
    calls = []

    def planner(key, policy, world, state):
        calls.append((np.asarray(key), int(state)))
        return np.zeros((3, 1), np.int32), {"ess_min_frac": float(len(calls) - 1)}

    out = run_episode(planner, world, policy, keys, replan_every=2, episode_steps=STEPS)
    assert out["num_plans"] == 5 and out["diagnostics"] == {"ess_min_frac": pytest.approx(2.0)}
    assert [k.tolist() for k, _ in calls] == [keys.plan[m].tolist() for m in (0, 2, 4, 6, 8)]
    assert [s for _, s in calls] == [0, 1, 1, 1, 1] and out["success"] == [0] * STEPS


def test_report_header_states_scale_methods_and_chunks_by_hand():
    """The paragraph above every table, on a hand-written config: 81 low-level steps in chunks of 8
    are ceil(81 / 8) = 11 chunks; each method's parameters as configured; 3 sessions are named as a
    resumed run; the bootstrap's resample count and the replanning interval as given."""
    from bench.report import report_header

    config = {"run": "toy", "profile": "quick", "profile_note": "a note", "seed": 3, "replan_every": 2,
              "world_model": "clone",
              "methods": {"baseline": {"kind": "decode", "temperature": 0.6},
                          "psmc": {"kind": "psmc", "num_particles": 64, "horizon": 10, "alpha": 2.5,
                                   "ess_threshold": 0.5, "ramp_chunks": 7, "resample_every": 2, "target": "policy"}}}
    header = report_header(config, ["baseline", "psmc"], 2000, 3, 81, 8, "a 64-core box (2026-12-01)")
    assert "episode horizon 81 low-level steps (11 chunks of 8)" in header
    assert "baseline: T=0.6; psmc: N=64, P=10, alpha=2.5, kappa=0.5, 7 ramp chunks, ESS check every 2, " \
           "target=policy." in header
    assert "replan every 2 chunks" in header and "(2000 resamples" in header
    assert "these results come from 3 processes (resumed)" in header
    assert "**Machine** that ran the episodes: a 64-core box (2026-12-01)." in header
    assert "(10 chunks of 8)" in report_header(config, ["psmc"], 50, 1, 80, 8, "")


def test_the_report_names_the_machines_that_ran_the_episodes_not_the_one_that_builds_it(full_run, tmp_path):
    """It named the machine and day of the process building the report: a --report-only elsewhere or later
    said that machine. Now the lines of sessions.jsonl of the sessions whose episodes are reported."""
    import shutil

    exp, out, _ = full_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    lines = [json.loads(line) for line in open(copy / "sessions.jsonl")]
    assert [s["machine"] for s in lines] == [machine_line()]  # recorded by the process that ran them
    lines[0].update(machine="a 64-core box", started="2026-12-01T10:00:00")
    lines.append({**lines[0], "session": "ran-nothing", "machine": "a laptop", "started": "2026-12-02T10:00:00"})
    (copy / "sessions.jsonl").write_text("".join(json.dumps(s) + "\n" for s in lines) + '{"cut short')
    md = build_report(exp, RunStore.open_readonly(str(copy)), num_resamples=20, make_plot=False)
    assert "**Machine** that ran the episodes: a 64-core box (2026-12-01)." in md, md
    lines[0]["execution"] = {**lines[0]["execution"], "executor": "ray"}  # the session is the driver's
    (copy / "sessions.jsonl").write_text("".join(json.dumps(s) + "\n" for s in lines))
    md = build_report(exp, RunStore.open_readonly(str(copy)), num_resamples=20, make_plot=False)
    assert "a 64-core box (the Ray driver; the episodes ran on its cluster's workers) (2026-12-01)." in md
    (copy / "sessions.jsonl").unlink()
    md = build_report(exp, RunStore.open_readonly(str(copy)), num_resamples=20, make_plot=False)
    assert "**Machine** that ran the episodes: not recorded" in md


def test_a_seed_outside_32_bits_is_refused_before_any_episode():
    """The command line refuses it too (test_cli); an Experiment built in code ran every episode with seed -1
    and then failed in the report's numpy seed sequence."""
    for bad in (-1, 2**32):
        with pytest.raises(ValueError, match=r"seed: expected an int in \[0, 2\*\*32 - 1\]"):
            make_experiment(seed=bad)
    make_experiment(seed=2**32 - 1)
