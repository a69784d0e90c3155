"""A tiny end-to-end run of `python -m bench toy` on the real toy world with the real psmc planners:
2 settings, 2 episodes, the smoke profile (8 particles), an untrained chunk head (--policy-init
random: the trained one would cost a training run here; its results are not checked, only the
pipeline: episode files, tables, plot, resume)."""
import json
import os

import bench.__main__ as cli


def test_toy_end_to_end_and_resume(tmp_path, capsys):
    out = str(tmp_path / "toy")
    argv = ["toy", "--profile", "smoke", "--settings", "training", "mid_episode_reposition", "--episodes", "2",
            "--methods", "baseline", "psmc", "--policy-init", "random", "--out", out, "--no-progress",
            "--bootstrap", "100"]
    assert cli.main(argv) == 0
    md = capsys.readouterr().out
    files = sorted(os.path.relpath(os.path.join(r, n), out) for r, _, ns in os.walk(out) for n in ns)
    episodes = [f for f in files if f.startswith("episodes")]
    assert len(episodes) == 2 * 2 * 2
    assert {"config.json", "results.md", "summary.json", "summary.png", "sessions.jsonl"} <= set(files)
    rec = json.load(open(os.path.join(out, "episodes", "mid_episode_reposition", "psmc", "00001.json")))
    assert len(rec["success"]) == 80 and rec["num_plans"] == 1 and rec["wall_s"] > 0
    assert json.load(open(os.path.join(out, "config.json")))["methods"]["psmc"]["num_particles"] == 8
    assert "Table A2" in md and "Training (IND)" in md and "Execution (OOD)" in md
    assert "Mid-episode object reposition" in md and "smoke scale" in md
    # resume: nothing is rerun, the tables are rebuilt from disk (the last line names the files written)
    assert cli.main([*argv, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "0 episodes run, 8 kept from disk" in err and err.rstrip().endswith("summary.json, summary.png")
    assert cli.main([*argv, "--resume", "--no-plot"]) == 0
    assert capsys.readouterr().err.rstrip().endswith(f"results in {out}/results.md, summary.json")
    # without --resume the folder is refused, nothing overwritten
    assert cli.main(argv) == 2
    assert "pass --resume" in capsys.readouterr().err
