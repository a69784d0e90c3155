"""A tiny end-to-end ``python -m bench maniskill`` run on the real simulator (random-weight policy, a
plumbing check), and its resume: a second run with --resume runs nothing and loses nothing."""
from __future__ import annotations

import json
import os

import pytest


from bench.__main__ import main as bench_main

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def _episode_files(out):
    found = []
    for root, _, files in os.walk(out):
        found += [os.path.join(root, f) for f in files if f.endswith(".json") and "episodes" in root]
    return sorted(found)


def test_smoke_run_and_resume(tmp_path, capsys):
    out = str(tmp_path / "run")
    argv = ["maniskill", "--profile", "smoke", "--settings", "mid_episode_reposition", "--methods",
            "baseline", "psmc", "--episodes", "1", "--policy-init", "random", "--backend", "local",
            "--out", out, "--no-plot", "--no-progress", "--bootstrap", "50"]
    assert bench_main(argv) == 0
    files = _episode_files(out)
    assert len(files) == 2, files
    records = [json.load(open(f)) for f in files]
    assert {r["method"] for r in records} == {"baseline", "psmc"}
    assert all(len(r["success"]) == 80 for r in records)
    assert "Power-SMC" in open(os.path.join(out, "results.md")).read()
    before = {f: os.path.getmtime(f) for f in files}
    assert bench_main(argv + ["--resume"]) == 0
    assert {f: os.path.getmtime(f) for f in _episode_files(out)} == before  # nothing rerun or lost
    assert "0 episodes run, 2 kept" in capsys.readouterr().err


def test_bad_workers_option_is_refused(tmp_path):
    with pytest.raises(SystemExit) as exc:
        bench_main(["maniskill", "--workers", "0", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2


@pytest.mark.parametrize("argv, message", [(["--backend", "local", "--workers", "2"],
                                            "argument --workers: read by --backend pool or ray only, not by --backend local"),
                                           (["--num-envs", "8"], "argument --num-envs: read by --backend gpu only, not by "
                                                                 "--backend pool")])
def test_an_option_of_another_backend_is_refused_by_name(argv, message, tmp_path, capsys, monkeypatch):
    """Each was dropped without a word (planted: no check -> the simulators built without it)."""
    monkeypatch.setattr("bench.maniskill.make_base_world", lambda *a, **k: pytest.fail("the run went on"))
    with pytest.raises(SystemExit) as exc:
        bench_main(["maniskill", *argv, "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and message in capsys.readouterr().err
