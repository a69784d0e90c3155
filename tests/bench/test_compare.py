"""``python -m bench compare``: runs of the real tabular world under two world models, side by side,
with each row naming its setting and the paired differences read from the runs' summary.json."""
import dataclasses
import json

import numpy as np

import bench.__main__ as cli
from bench.experiment import Experiment, run_config, run_experiment
from bench.report import build_report
from bench.methods import MethodSpec
from bench.metrics import episode_arrays
from bench.names import folder_setting
from bench.profiles import Profile
from bench.store import RunStore
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld

PROFILE = Profile(name="tiny", episodes=6, replan_every=3, note="tiny test scale",
                  methods=(MethodSpec.decoding("baseline", 0.6),
                           MethodSpec.power_smc("psmc", num_particles=8, horizon=3, ramp_chunks=0)))
ONE_PARTICLE = dataclasses.replace(PROFILE, methods=(PROFILE.methods[0], MethodSpec.power_smc(
    "psmc", num_particles=1, horizon=3, ramp_chunks=0)))  # psmc with one particle, the same baseline


def noisy_world():
    """3 states; chunk 1 usually leads to the success state 2, chunk 0 usually does not."""
    t = np.array([[[0.8, 0.1, 0.1], [0.1, 0.1, 0.8]]] * 3)
    world = TabularWorld.from_probs(t, success_states=np.array([False, False, True]), num_bins=2)
    return world, TabularPolicy(np.array([[[0.5, 0.0]], [[0.0, 0.0]], [[0.0, 2.0]]], np.float32))


def run(out, world_model, profile=PROFILE, settings=("training", "shifted"), episodes=6, seed=0, world_name="noisy"):
    world, policy = noisy_world()
    axes = {a: [s] for a, s in (("training", "training"), ("shift", "shifted")) if s in settings}
    exp = Experiment(run="tabular", profile=profile, methods=("baseline", "psmc"), settings=settings,
                     axes=axes, episodes=episodes, seed=seed, replan_every=3,
                     world_model=world_model, world_for_setting=lambda s: world, policy=policy,
                     world_info={"name": world_name}, policy_info={"name": "tabular"}, episode_steps=6, chunk_len=1)
    with RunStore.open(str(out), run_config(exp), resume=False) as store:
        run_experiment(exp, store, progress=False, log=lambda s: None)
        build_report(exp, store, num_resamples=50, make_plot=False)
    return json.load(open(out / "summary.json"))


def test_compare_names_each_setting_and_reads_the_paired_differences(tmp_path, capsys):
    clone = run(tmp_path / "clone", "clone")
    resampled = run(tmp_path / "resampled", "resampled")
    assert clone["world_model"] == "clone" and clone["replan_every"] == 3
    assert clone["diagnostics"]["psmc"]["plans per episode"] == 2.0
    out_md = tmp_path / "compare.md"
    assert cli.main(["compare", str(tmp_path / "clone"), str(tmp_path / "resampled"), "--out", str(out_md)]) == 0
    md = capsys.readouterr().out
    assert md.strip() == out_md.read_text().strip()
    assert "| `clone`, replan every 3 (tiny, 6 ep.) | Training (IND) |" in md
    assert "| `resampled`, replan every 3 (tiny, 6 ep.) | Training (IND) |" in md
    diff = clone["differences_to_baseline"]["ood_average"]["psmc"]["success_once"]
    expected = f"{diff['value']:+.3f} [{diff['low']:+.3f}, {diff['high']:+.3f}]"
    ood_rows = [line for line in md.splitlines() if "| OOD average | Success@once" in line]
    assert len(ood_rows) == 2 and expected in ood_rows[0].replace("**", "")
    assert "2 plans" in md and "1.00x" in md
    values = [line for line in md.splitlines() if "| OOD average |" in line][0]
    base = resampled["ood_average"]["baseline"]
    assert f"{base['success_once']['value']:.3f} / {base['success_at_end']['value']:.3f}" in \
        [line for line in md.splitlines() if "| OOD average |" in line][1]
    assert values.count("/") == 4
    # two runs of one label (here the same run twice; another seed or alpha reads alike): each names its folder
    assert cli.main(["compare", str(tmp_path / "clone"), str(tmp_path / "clone") + "/"]) == 0
    labels = [line.split(" | ")[0] for line in capsys.readouterr().out.splitlines() if "| Training (IND) |" in line]
    assert labels[:2] == [f"| `clone`, replan every 3 (tiny, 6 ep.), {tmp_path / 'clone'}",
                          f"| `clone`, replan every 3 (tiny, 6 ep.), {tmp_path / 'clone'}/"], labels
    assert cli.main(["compare", str(tmp_path / "clone"), "--per-setting", "actions"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| Shifted |")]
    d = clone["differences_to_baseline"]["settings"]["shifted"]["psmc"]["actions"]
    assert len(rows) == 1 and f"{d['value']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]" in rows[0].replace("**", "")


def test_compare_refuses_a_folder_without_summary_and_an_out_it_cannot_write(tmp_path, capsys):
    import pytest

    assert cli.main(["compare", str(tmp_path)]) == 2  # an error line, no traceback
    assert "error: " in (err := capsys.readouterr().err) and "summary.json not found" in err
    (tmp_path / "a_file").write_text("")
    for out, message in ((tmp_path, "is a folder, not a file"), (tmp_path / "a_file" / "x.md", "is not a folder")):
        with pytest.raises(SystemExit) as exc:  # at parsing: before any run folder is read
            cli.main(["compare", str(tmp_path), "--out", str(out)])
        assert exc.value.code == 2 and "argument --out: " in (err := capsys.readouterr().err) and message in err


# -- the tables on a hand-built summary.json (every number distinct, so a wrong field shows) -----

def _est(value, low=None, high=None, n=10):
    return {"value": value, "low": value if low is None else low, "high": value if high is None else high, "n": n}


def _block(once, end, actions, latency):
    return {"success_once": _est(once), "success_at_end": _est(end), "actions": _est(actions),
            "latency": _est(latency)}


def _diff(once, end, actions):
    """Differences with intervals: success_once excludes 0 (bold), the others straddle it."""
    return {"success_once": _est(once, once - 0.05, once + 0.05), "success_at_end": _est(end, end - 0.5, end + 0.5),
            "actions": _est(actions, actions - 10.0, actions + 10.0)}


def _summary():
    return {
        "world_model": "clone", "replan_every": 2, "profile": "quick", "methods": ["baseline", "psmc"],
        "baseline": "baseline", "training_axis": "training", "axis_order": ["training", "vision"],
        "axis_settings": {"training": ["training"], "vision": ["unseen_table", "dynamic_noise_weak"]},
        "counts": {"training": {"baseline": 10, "psmc": 10}, "unseen_table": {"baseline": 10, "psmc": 8},
                   "dynamic_noise_weak": {"baseline": 9, "psmc": 10}},
        "axes": {"training": {"baseline": _block(0.5, 0.25, 40.0, 1.0), "psmc": _block(0.625, 0.375, 35.5, 2.5)},
                 "vision": {"baseline": _block(0.125, 0.07, 70.0, 1.0), "psmc": _block(0.3, 0.2, 60.4, 3.5)}},
        "ood_average": {"baseline": _block(0.125, 0.07, 70.0, 1.0), "psmc": _block(0.3, 0.2, 60.4, 3.5)},
        "settings": {"training": {"baseline": _block(0.5, 0.25, 40.0, 1.0), "psmc": _block(0.625, 0.375, 35.5, 2.5)},
                     "unseen_table": {"baseline": _block(0.2, 0.1, 65.0, 1.0), "psmc": _block(0.4, 0.3, 55.0, 3.0)},
                     "dynamic_noise_weak": {"baseline": _block(0.05, 0.025, 75.0, 1.0),
                                            "psmc": _block(0.2, 0.1, 65.5, 4.0)}},
        "differences_to_baseline": {
            "settings": {"training": {"psmc": _diff(0.125, 0.125, -4.5)},
                         "unseen_table": {"psmc": _diff(0.2, 0.2, -10.0)},
                         "dynamic_noise_weak": {"psmc": _diff(0.15, 0.075, -9.5)}},
            "axes": {"training": {"psmc": _diff(0.125, 0.125, -4.5)}, "vision": {"psmc": _diff(0.175, 0.1375, -9.75)}},
            "ood_average": {"psmc": _diff(0.175, 0.1375, -9.75)}},
        "diagnostics": {"psmc": {"plans per episode": 4.0}},
    }


def _rows(md):
    return [[c.strip() for c in line.strip("|").split("|")] for line in md.splitlines() if line.startswith("| ")]


def test_compare_tables_print_the_run_values_costs_and_differences_of_a_hand_built_summary(tmp_path):
    """Each cell against the number written into summary.json by hand: the label names the world
    model, replan interval, profile and the episode range of the cells (8-10); the values row of a
    split is Success@once / Success@end / Actions of that split; the cost row is the OOD-average
    latency and plans per episode; the differences are method - baseline with their intervals, bold
    where the interval excludes 0; the per-setting table has one row per setting in axis order."""
    from bench.compare import differences_table, load_run, settings_table, values_table

    (tmp_path / "summary.json").write_text(json.dumps(_summary()))
    run = load_run(str(tmp_path))
    label = "`clone`, replan every 2 (quick, 8-10 ep.)"
    assert run.label == label
    assert _rows(values_table([run]))[1:] == [
        [label, "Training (IND)", "0.500 / 0.250 / 40.0", "0.625 / 0.375 / 35.5"],
        ["", "Vision (OOD)", "0.125 / 0.070 / 70.0", "0.300 / 0.200 / 60.4"],
        ["", "OOD average", "0.125 / 0.070 / 70.0", "0.300 / 0.200 / 60.4"],
        ["", "cost: latency, plans/episode", "1.00x", "3.50x, 4 plans"],
    ]
    diffs = _rows(differences_table([run]))[1:]
    assert diffs[:3] == [
        [label, "Training (IND)", "Success@once ↑", "**+0.125** [+0.075, +0.175]"],
        ["", "", "Success@end ↑", "+0.125 [-0.375, +0.625]"],
        ["", "", "Actions ↓", "-4.50 [-14.50, +5.50]"],
    ]
    assert diffs[6] == ["", "OOD average", "Success@once ↑", "**+0.175** [+0.125, +0.225]"]
    per_setting = _rows(settings_table(run.summary, run.label, "actions"))[1:]
    assert per_setting == [["Training (IND)", "40.0", "35.5", "-4.50 [-14.50, +5.50]"],
                           ["Unseen table", "65.0", "55.0", "-10.00 [-20.00, +0.00]"],
                           ["Dynamic noise (weak)", "75.0", "65.5", "-9.50 [-19.50, +0.50]"]]
    # --splits selects the axes whose settings get a row (ood_average: every OOD axis)
    assert _rows(settings_table(run.summary, run.label, "actions", ["training"]))[1:] == per_setting[:1]
    assert _rows(settings_table(run.summary, run.label, "actions", ["ood_average"]))[1:] == per_setting[1:]
    assert _rows(settings_table(run.summary, run.label, "actions", ["vision", "training"]))[1:] == per_setting
    assert [r[1] for r in _rows(values_table([run], splits=["ood_average"]))[1:]] == \
        ["OOD average", "cost: latency, plans/episode"]


def test_across_pairs_one_method_episode_by_episode_between_runs(tmp_path, capsys):
    """--across psmc: psmc with 1 particle in the resampled model minus psmc with 8 in the clone, per
    episode; its OOD value is the difference of the two runs' psmc means (same episodes), and the
    baseline of both runs (the same decoding episodes) differs by exactly zero."""
    a = run(tmp_path / "a", "clone")
    b = run(tmp_path / "b", "resampled", ONE_PARTICLE)
    folders = [str(tmp_path / "a"), str(tmp_path / "b")]
    assert cli.main(["compare", *folders, "--across", "psmc"]) == 0
    md = capsys.readouterr().out
    # a folder after the option (argparse alone stopped the folders at --across and refused the second)
    assert cli.main(["compare", folders[0], "--across", "psmc", folders[1]]) == 0
    assert capsys.readouterr().out == md
    expected = b["ood_average"]["psmc"]["actions"]["value"] - a["ood_average"]["psmc"]["actions"]["value"]
    lines = md.splitlines()
    ood = next(i for i, line in enumerate(lines) if line.startswith("| OOD average | Success@once"))
    row = lines[ood + 2]  # the OOD average's Actions row
    assert abs(expected) > 0.05 and f"{expected:+.2f}" in row.replace("**", ""), (row, expected)
    assert cli.main(["compare", *folders, "--across", "baseline"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if "[" in line]
    assert rows and all("+0.000 [+0.000, +0.000]" in r or "+0.00 [+0.00, +0.00]" in r for r in rows)


def test_across_per_setting_pairs_each_setting_on_its_own(tmp_path, capsys):
    """--across psmc --per-setting actions: a row per setting with psmc's value in each run and the paired
    difference, b's psmc mean minus a's on that setting (the option was ignored with --across)."""
    a = run(tmp_path / "a", "clone")
    b = run(tmp_path / "b", "resampled", ONE_PARTICLE)
    assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--across", "psmc",
                     "--per-setting", "actions"]) == 0
    lines = capsys.readouterr().out.splitlines()
    title = lines.index("Actions ↓ per setting, Power-SMC across runs")
    assert lines[title + 2] == "| Setting | run 0 | run 1 | run 1 - run 0 |"
    rows = [line.split(" | ") for line in lines[title + 4:] if line.startswith("| ")]
    expected = [b["settings"][s]["psmc"]["actions"]["value"] - a["settings"][s]["psmc"]["actions"]["value"]
                for s in ("training", "shifted")]
    assert len(rows) == 2 and max(map(abs, expected)) > 0.05, (rows, expected)
    for row, s, diff in zip(rows, ("training", "shifted"), expected):
        assert row[1:3] == [f"{a['settings'][s]['psmc']['actions']['value']:.1f}",
                            f"{b['settings'][s]['psmc']['actions']['value']:.1f}"], row
        assert row[3].replace("**", "").startswith(f"{diff:+.2f} ["), (row, diff)


def test_across_pairs_only_the_settings_every_run_holds(tmp_path, capsys):
    """A later run with fewer settings (resampled on the shifted setting only): --across pairs over that
    setting, says so, and leaves out the splits it cannot pair (here the training axis)."""
    a = run(tmp_path / "a", "clone")
    b = run(tmp_path / "b", "resampled", settings=("shifted",))
    assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--across", "psmc"]) == 0
    md = capsys.readouterr().out
    assert "- paired over the settings every run holds: shifted" in md
    assert "Training (IND)" not in md
    lines = md.splitlines()
    row = lines[next(i for i, line in enumerate(lines) if line.startswith("| OOD average | Success@once")) + 2]
    expected = b["settings"]["shifted"]["psmc"]["actions"]["value"] - a["settings"]["shifted"]["psmc"]["actions"]["value"]
    assert f"{expected:+.2f}" in row.replace("**", ""), (row, expected)


def test_across_pairs_only_the_episodes_every_run_holds(tmp_path, capsys):
    """A later run with fewer episodes (3 of the first run's 6, the same seed: the same first 3): --across
    pairs those 3 episodes, says so, and its difference is b's mean minus a's mean over them."""
    run(tmp_path / "a", "clone")
    b = run(tmp_path / "b", "resampled", settings=("shifted",), episodes=3)
    assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--across", "psmc"]) == 0
    md = capsys.readouterr().out
    assert "- paired over the episodes every run holds: shifted 3 of 6" in md
    first = episode_arrays(RunStore.open_readonly(str(tmp_path / "a")).load(folder_setting("shifted"), "psmc"))
    assert list(first["episode"][:3]) == [0, 1, 2]
    expected = b["settings"]["shifted"]["psmc"]["actions"]["value"] - first["actions"][:3].mean()
    lines = md.splitlines()
    row = lines[next(i for i, line in enumerate(lines) if line.startswith("| OOD average | Success@once")) + 2]
    assert "—" not in row and f"{expected:+.2f}" in row.replace("**", ""), (row, expected)


def test_across_refuses_runs_it_cannot_pair_naming_why(tmp_path, capsys):
    """--across needs two folders (a parser error), the same seed and world (else the episodes differ) and the
    method in the first run: each refusal is an error line with exit 2 (RunFolderError for load_run's callers)."""
    import pytest

    run(tmp_path / "a", "clone")
    with pytest.raises(SystemExit) as exc:
        cli.main(["compare", str(tmp_path / "a"), "--across", "psmc"])
    assert exc.value.code == 2 and "argument --across: give at least two run folders" in capsys.readouterr().err
    # the seed and the world are read from config.json (summary.json has neither: the seed check never fired)
    run(tmp_path / "b", "clone", seed=1)
    run(tmp_path / "c", "clone", world_name="other")
    folders = [str(tmp_path / "a"), str(tmp_path / "b")]
    assert cli.main(["compare", *folders, "--across", "psmc"]) == 2
    assert "--across: the runs' seeds differ (0, 1)" in capsys.readouterr().err
    assert cli.main(["compare", folders[0], str(tmp_path / "c"), "--across", "psmc"]) == 2
    assert "--across: the runs' worlds differ (noisy, other)" in capsys.readouterr().err
    # side by side (no pairing), runs of two worlds are shown, each label naming its world
    assert cli.main(["compare", folders[0], str(tmp_path / "c")]) == 0
    md = capsys.readouterr().out
    assert "| noisy: `clone`, replan every 3" in md and "| other: `clone`, replan every 3" in md
    assert cli.main(["compare", *folders[:1], *folders[:1], "--across", "mh"]) == 2
    assert f"--across: {folders[0]} has no episodes of method 'mh'" in capsys.readouterr().err

    # a --splits name that is a split of none of the runs: it printed empty tables with exit 0
    for argv in ([folders[0]], [folders[0], folders[0], "--across", "psmc"]):
        assert cli.main(["compare", *argv, "--splits", "shift", "ood_averag"]) == 2
        assert ("--splits: 'ood_averag' is a split of none of the runs (they have training, shift, ood_average)"
                in capsys.readouterr().err)
