"""``python -m bench sweep`` on the real toy world with the real Power-SMC planner (an untrained chunk
head, --policy-init random: the pipeline is checked, not the results): a small grid end to end
(episode files, sweep.md / sweep.json / sweep.png, planner cost), resume (nothing rerun; an added grid
point runs only its own episodes), one compiled program for the whole alpha x kappa grid
(``chex.assert_max_traces`` on the planner; the batched episode program compiled once per shape),
and bad input named before any work."""
import json
import os

import chex
import jax
import pytest

import bench.__main__ as cli
import bench.batched as batched
import bench.methods as methods
from bench.sweep import grid_methods, grid_name

BASE = ["sweep", "--horizon", "2", "--particles", "4", "--settings", "training", "unseen_table",
        "--policy-init", "random", "--no-progress", "--bootstrap", "50"]


def episode_files(out):
    return sorted(os.path.relpath(os.path.join(r, n), out) for r, _, ns in os.walk(os.path.join(out, "episodes"))
                  for n in ns)


@pytest.fixture
def counted_planner(monkeypatch):
    """bench.methods._psmc_plan replaced by a fresh jit of the same function that fails on a 2nd trace."""
    chex.clear_trace_counter()  # chex counts per function, across tests
    counted = jax.jit(chex.assert_max_traces(methods._psmc_plan.__wrapped__, n=1))
    monkeypatch.setattr(methods, "_psmc_plan", counted)
    return counted


def test_small_grid_end_to_end_resume_and_one_trace(tmp_path, capsys, counted_planner):
    out = str(tmp_path / "sweep")
    argv = BASE + ["--alpha", "1", "4", "--ess-threshold", "0.5", "1", "--episodes", "2", "--out", out]
    assert cli.main(argv) == 0  # 2 alphas x 2 kappas: the planner traced once (chex raises otherwise)
    md = capsys.readouterr().out
    names = [grid_name(a, 4, 2, k) for k in (0.5, 1.0) for a in (1.0, 4.0)]
    assert names[0] == "psmc-a1-N4-P2-k0.5"
    files = episode_files(out)
    assert len(files) == 2 * (1 + 4) * 2
    for f in ("sweep.md", "sweep.json", "sweep.png", "results.md", "config.json"):
        assert os.path.getsize(os.path.join(out, f)) > 0
    rows = {r["method"]: r for r in json.load(open(os.path.join(out, "sweep.json")))["rows"]}
    assert list(rows)[0] == "baseline" and set(rows) == {"baseline", *names}
    assert rows["baseline"]["propagations"] == 0
    # toy: 10 chunks, replan every P=2 -> 5 plans of N x P = 8 propagations
    assert all(rows[n]["propagations"] == 5 * 4 * 2 and rows[n]["wall_s"] > 0 for n in names)
    assert {(rows[n]["alpha"], rows[n]["ess_threshold"]) for n in names} == {(1.0, .5), (4.0, .5), (1.0, 1.), (4.0, 1.)}
    r = rows["psmc-a4-N4-P2-k1"]
    assert set(r["differences"]) == {"training", "ood_average"} and r["differences"]["training"]["actions"]["n"] == 2
    assert "| psmc-a4-N4-P2-k1 | 4 | 4 | 2 | 1 |" in md and "OOD avg. ΔS@once" in md
    rec = json.load(open(os.path.join(out, "episodes", "unseen_table", "psmc-a1-N4-P2-k0.5", "00001.json")))
    assert rec["num_plans"] == 5 and len(rec["success"]) == 80
    # resume: nothing rerun
    assert cli.main(argv + ["--resume"]) == 0
    assert "0 episodes run, 20 kept from disk" in capsys.readouterr().err
    # an added alpha: only its own episodes run (2 settings x 2 kappas x 2 episodes), still one trace
    assert cli.main(BASE + ["--alpha", "1", "4", "8", "--ess-threshold", "0.5", "1", "--episodes", "2", "--out", out,
                            "--resume"]) == 0
    assert "8 episodes run, 20 kept from disk" in capsys.readouterr().err
    assert len(episode_files(out)) == 28
    # without --resume the folder is refused
    assert cli.main(argv) == 2
    assert "pass --resume" in capsys.readouterr().err
    # --report-only reports the grid points of its options: one the folder lacks is named (it was a KeyError)
    assert cli.main(BASE + ["--alpha", "2", "--episodes", "2", "--out", out, "--report-only"]) == 2
    assert "--report-only: " + repr(out) + " holds no grid point psmc-a2-N4-P2-k0.5" in capsys.readouterr().err
    assert cli.main(argv + ["--report-only", "--no-plot"]) == 0 and "| psmc-a4-N4-P2-k1 |" in capsys.readouterr().out


def test_batched_sweep_compiles_once_per_shape_and_compares_the_two_schedules(tmp_path, capsys, monkeypatch):
    chex.clear_trace_counter()  # the planner traced once per schedule (the schedule is static), never again
    monkeypatch.setattr(methods, "_psmc_plan", jax.jit(chex.assert_max_traces(methods._psmc_plan.__wrapped__, n=2)))
    before = len(batched._COMPILED)
    out = str(tmp_path / "b")
    # no serial latency subset: the planner is traced only inside the batch programs
    one_setting = [a for a in BASE if a != "unseen_table"]  # --settings training (a second --settings would add to it)
    assert cli.main(one_setting + ["--alpha", "1.5", "2.5", "--ess-threshold", "0", "0.7", "--episodes", "3", "--out",
                                   out, "--batch-episodes", "2", "--latency-episodes", "0",
                                   "--schedule", "ramp", "adaptive"]) == 0
    # baseline and one psmc program per schedule (N=4, P=2): three programs for 8 grid points x 2 batches each
    assert len(batched._COMPILED) - before == 3
    recs = [json.load(open(os.path.join(out, f))) for f in episode_files(out)]
    assert len(recs) == 9 * 3 and all(r["batch"]["size"] == 2 for r in recs)
    rows = {r["method"]: r for r in json.load(open(os.path.join(out, "sweep.json")))["rows"]}
    assert rows["psmc-a2.5-N4-P2-k0.7-adaptive"]["schedule"] == "adaptive"
    assert rows["psmc-a2.5-N4-P2-k0.7"]["schedule"] == "ramp"
    pairs = {r["ramp"]: r for r in json.load(open(os.path.join(out, "sweep.json")))["schedules"]}
    assert set(pairs) == {grid_name(a, 4, 2, k) for a in (1.5, 2.5) for k in (0.0, 0.7)}
    assert pairs["psmc-a2.5-N4-P2-k0.7"]["method"] == "psmc-a2.5-N4-P2-k0.7-adaptive"
    assert pairs["psmc-a2.5-N4-P2-k0.7"]["differences"]["training"]["success_once"]["n"] == 3
    assert "## Adaptive exponent schedule vs the fixed ramp" in open(os.path.join(out, "sweep.md")).read()
    config = json.load(open(os.path.join(out, "config.json")))["methods"]
    assert config["psmc-a2.5-N4-P2-k0.7-adaptive"]["schedule"] == "adaptive"
    assert "schedule" not in config["psmc-a2.5-N4-P2-k0.7"]  # the default: folders from before stay resumable
    adaptive = [r for r in recs if r["method"].endswith("-adaptive")]
    assert adaptive and all(1.0 <= r["diagnostics"]["final_exponent"] <= 2.5 for r in adaptive)
    assert not any("final_exponent" in r["diagnostics"] for r in recs if r["method"] not in {a["method"] for a in adaptive})


def test_grid_floats_share_one_trace():
    """Grid values given as ints (alpha=1) are stored as floats: the same traced leaf type as 2.5."""
    specs = grid_methods([1, 2.5], [4], [2], [0, 1])
    leaves = {tuple(str(jax.typeof(x)) for x in jax.tree_util.tree_leaves(s.config())) for s in specs}
    assert len(leaves) == 1


@pytest.mark.parametrize("args, message", [
    (["--alpha", "0"], "argument --alpha: must lie in (0"),
    (["--alpha", "nan"], "argument --alpha: must lie in"),
    (["--ess-threshold", "1.5"], "argument --ess-threshold: must lie in [0, 1]"),
    (["--particles", "0"], "argument --particles: must be >= 1"),
    (["--horizon", "4", "--replan-every", "5"], "--replan-every: 5 exceeds the smallest --horizon (4)"),
    (["--alpha", "2", "2"], "--alpha: repeated value"),
    (["--schedule", "linear"], "--schedule: invalid choice: 'linear'"),
    (["--settings", "nosuch"], "--settings: unknown name 'nosuch'"),
])
def test_bad_input_is_named(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exc:
        cli.main(["sweep", "--policy-init", "random", "--out", str(tmp_path / "x"), *args])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x")


def test_planner_cost_is_propagations_and_seconds_per_episode_by_hand():
    """A psmc grid point N = 16, P = 5 over three episodes of 2, 3 and 4 plans: 16 x 5 x mean(2, 3, 4)
    = 240 propagations per episode; seconds per episode average a serial episode's own wall clock
    (1.5 s) with a batched episode's share of its batch (8 s over 4 episodes = 2 s, twice): (1.5 + 2 +
    2) / 3; latency only from the serial episode. Decoding makes no propagations."""
    from bench.sweep import planner_cost

    batch = {"wall_s": 8.0, "episodes": 4, "size": 8, "mode": "map"}
    records = [{"num_plans": 2, "wall_s": 1.5}, {"num_plans": 3, "wall_s": None, "batch": batch},
               {"num_plans": 4, "wall_s": None, "batch": batch}]
    cost = planner_cost({"kind": "psmc", "num_particles": 16, "horizon": 5}, records)
    assert cost == {"propagations": pytest.approx(240.0), "wall_s": pytest.approx(5.5 / 3),
                    "latency_s": pytest.approx(1.5), "episodes": 3}
    assert planner_cost({"kind": "decode"}, records[:1])["propagations"] == 0
    assert planner_cost({"kind": "decode"}, []) == {"propagations": None, "wall_s": None, "latency_s": None,
                                                    "episodes": 0}
