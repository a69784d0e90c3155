"""``python -m bench metaworld`` end to end at plumbing scale (real MuJoCo, the multi-task head with
random weights): the report and summary.json in bench toy's layout with settings keyed task/setting,
per-task blocks, a resumed run that reruns nothing, and compare reading its folder."""
from __future__ import annotations

import json

import pytest

from bench.__main__ import main

pytestmark = pytest.mark.metaworld


def _run(out, *extra):
    return main(["metaworld", "--profile", "smoke", "--policy-init", "random", "--tasks", "pick-place-v3",
                 "--settings", "training", "--methods", "baseline", "lt0.25", "--episodes", "1", "--backend", "local",
                 "--out", str(out), "--no-plot", "--no-progress", "--bootstrap", "50", *extra])


def test_smoke_run_writes_the_toy_layout_and_resumes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert _run(out) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["settings"]) == ["pick-place-v3/training"]
    cell = summary["settings"]["pick-place-v3/training"]["lt0.25"]["success_once"]
    assert set(cell) >= {"value", "low", "high", "n"} and cell["n"] == 1
    assert summary["axis_settings"] == {"training": ["pick-place-v3/training"]}
    assert "pick-place-v3" in summary["per_task"]
    assert "Per task: pick-place-v3" in (out / "results.md").read_text()
    capsys.readouterr()
    assert _run(out, "--resume") == 0
    assert "0 episodes run, 2 kept from disk" in capsys.readouterr().err
    # the same settings with another task list: its world differs; refused before the policy (it was after)
    monkeypatch.setattr("bench.metaworld.random_chunk_policy", lambda *a: pytest.fail("the policy came first"))
    assert main(["metaworld", "--profile", "smoke", "--policy-init", "random", "--tasks", "pick-place-v3", "push-v3",
                 "--settings", "pick-place-v3/training", "--methods", "baseline", "lt0.25", "--episodes", "1",
                 "--out", str(out), "--resume"]) == 2
    assert "world.tasks" in capsys.readouterr().err
    monkeypatch.undo()
    # compare --across finds the episodes of a "task/setting" key in the folder "task.setting"
    assert main(["compare", str(out), str(out), "--across", "lt0.25"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| Training (IND) |")]
    assert rows == ["| Training (IND) | Success@once ↑ | +0.000 [+0.000, +0.000] |"], rows


def test_a_dead_ray_address_variable_is_refused_before_the_policy(tmp_path, capsys, monkeypatch):
    """--backend ray: the actors join the cluster RAY_ADDRESS names, after the policy (15-20 minutes to train); a
    dead one is refused first, naming the variable (planted: no early probe -> the policy came first)."""
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    monkeypatch.setattr("bench.metaworld.load_or_train", lambda *a, **k: pytest.fail("the policy came first"))
    assert main(["metaworld", "--profile", "smoke", "--tasks", "pick-place-v3", "--settings", "training",
                 "--methods", "baseline", "--episodes", "1", "--backend", "ray", "--out", str(tmp_path / "run"),
                 "--policy-cache", str(tmp_path / "policies"), "--no-plot", "--no-progress"]) == 2
    assert "RAY_ADDRESS: no Ray cluster answers at '127.0.0.1:1'" in capsys.readouterr().err


def test_bad_options_are_refused_by_name(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["metaworld", "--tasks", "pick-place-v2", "--out", str(tmp_path / "x")])
    assert "argument --tasks: unknown Meta-World v3 task 'pick-place-v2'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["metaworld", "--settings", "moon", "--out", str(tmp_path / "y")])
    assert "argument --settings: unknown name 'moon'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # named as typed, with the task/setting keys of the help (it said 'push-v3.nope')
        main(["metaworld", "--settings", "push-v3/nope", "--out", str(tmp_path / "y")])
    err = " ".join(capsys.readouterr().err.split())
    assert "unknown name 'push-v3/nope' (choose from pick-place-v3/training," in err and "push-v3.training" not in err
    for argv, what in ((["--tasks", ","], "--tasks: no task"), (["--settings", ","], "--settings: no setting"),
                       (["--tasks", "drawer-open-v3", "--settings", "mid_episode_reposition"], "--settings: no setting")):
        with pytest.raises(SystemExit):  # an empty selection is refused, not read as "all"
            main(["metaworld", *argv, "--out", str(tmp_path / "z")])
        assert f"argument {what} selected" in capsys.readouterr().err


def test_workers_with_the_local_backend_is_refused_by_name(tmp_path, capsys, monkeypatch):
    """One env per task in this process: --workers was dropped without a word (planted: no check -> the policy)."""
    monkeypatch.setattr("bench.metaworld.load_or_train", lambda *a, **k: pytest.fail("the run went on"))
    with pytest.raises(SystemExit):
        main(["metaworld", "--backend", "local", "--workers", "3", "--out", str(tmp_path / "x")])
    assert "argument --workers: read by --backend pool or ray only, not by --backend local" in capsys.readouterr().err


def test_help_lists_the_settings_as_summary_json_keys_them(capsys):
    # it listed the run folder's names ("push-v3.training"), not the task/setting keys of summary.json and the docs
    with pytest.raises(SystemExit):
        main(["metaworld", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "push-v3/training" in text.replace("- ", "-") and "push-v3.training" not in text.replace("- ", "-")
