"""``python -m bench perf``: a tiny real run writes the report, the JSON and the plots; bad input is refused.

No timing is asserted (speed is the benchmark's business): only that the files exist and hold the
measured sections.
"""
from __future__ import annotations

import json

import pytest

from bench.__main__ import main


def test_tiny_run_writes_report_json_and_plots(tmp_path):
    out = tmp_path / "perf"
    status = main(["perf", "--profile", "tiny", "--sections", "limit,resampling", "--random-policy-only",
                   "--out", str(out)])
    assert status == 0
    results = json.loads((out / "perf.json").read_text())
    assert set(results) >= {"meta", "limit", "resampling"}
    assert "error" not in results["limit"] and "error" not in results["resampling"]
    ratio = results["limit"]["policies"]["random"]["ratio_to_limit"]["psmc"]
    assert ratio > 0
    assert [r["num_particles"] for r in results["resampling"]["rows"]] == [64, 256]
    report = (out / "report.md").read_text()
    assert "psmc / limit" in report and "BlackJAX" in report
    for png in ("limit.png", "resampling.png"):
        assert (out / png).stat().st_size > 1000
    assert "![limit.png](limit.png)" in report


def test_unknown_section_is_refused_before_any_work(tmp_path):
    with pytest.raises(SystemExit, match="--sections"):
        main(["perf", "--sections", "limit,nonsense", "--out", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()
