"""``python -m bench perf``: a tiny real run writes the report, the JSON and the plots; bad input is refused.

No timing is asserted (speed is the benchmark's business): only that the files exist and hold the
measured sections.
"""
from __future__ import annotations

import json

import pytest

from bench.__main__ import main
from bench.perf.report import write_report


def test_tiny_run_writes_report_json_and_plots(tmp_path):
    out = tmp_path / "perf"
    # resampling only: the sections on the toy world spend their time compiling it (~10 s each here);
    # `python -m bench perf --profile tiny` exercises all of them by hand
    status = main(["perf", "--profile", "tiny", "--sections", "resampling", "--random-policy-only",
                   "--out", str(out)])
    assert status == 0
    results = json.loads((out / "perf.json").read_text())
    assert set(results) >= {"meta", "resampling"}
    assert "error" not in results["resampling"]
    rows = results["resampling"]["rows"]
    assert [r["num_particles"] for r in rows] == [64, 256]
    assert all(r["times"]["psmc_from_log_weights"]["median_s"] > 0 for r in rows)
    report = (out / "report.md").read_text()
    assert "BlackJAX" in report and "| 256 |" in report
    assert (out / "resampling.png").stat().st_size > 1000
    assert "![resampling.png](resampling.png)" in report
    assert "CPU (" in report and ", no GPU" in report  # the CPU's model, and no accelerator on this machine
    # a run on a GPU does not say "no GPU" (it did, whatever jax.devices() held)
    on_gpu = {**results, "meta": {**results["meta"], "devices": ["cuda:0"]}}
    (tmp_path / "gpu").mkdir()
    assert "no GPU" not in write_report(on_gpu, tmp_path / "gpu").read_text()
    # --resume keeps the finished section instead of measuring it again
    before = (out / "perf.json").read_text()
    assert main(["perf", "--profile", "tiny", "--sections", "resampling", "--random-policy-only", "--resume",
                 "--out", str(out)]) == 0
    again = json.loads((out / "perf.json").read_text())
    assert again["resampling"] == json.loads(before)["resampling"]
    assert again["meta"]["resumed_sections"] == ["resampling"]


def test_bad_options_are_refused_by_name_before_any_work(tmp_path, capsys):
    for argv, message in ((["--sections", "limit,nonsense"], "argument --sections: unknown section 'nonsense'"),
                          (["--sections", ","], "argument --sections: no section selected"),
                          (["--quick", "--profile", "tiny"], "argument --profile: 'tiny' disagrees with --quick")):
        with pytest.raises(SystemExit) as exc:
            main(["perf", *argv, "--out", str(tmp_path / "x")])
        assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
