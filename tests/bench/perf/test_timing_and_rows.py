"""The numbers ``python -m bench perf`` reports, on constructed timings: the median of per-round
ratios (not the ratio of medians), the per-candidate summaries, the interleaved round order, and the
limit table's "/ limit" and "extra ms per chunk" columns, each against a hand computation."""
from __future__ import annotations

import pytest

from bench.perf import report
from bench.perf import timing as pt

# Three interleaved rounds of two candidates. Per-round ratios a / b: 2/1, 9/3, 4/8 -> median 2.0;
# the ratio of the medians is 4 / 3 instead, so a report that divides medians is caught.
A = [2.0, 9.0, 4.0]
B = [1.0, 3.0, 8.0]


def test_median_ratio_is_the_median_of_per_round_ratios():
    assert pt.median_ratio(A, B) == pytest.approx(2.0)
    assert pt.median_ratio(B, A) == pytest.approx(0.5)  # 1/2, 3/9, 8/4 -> median 1/2 (medians: 3/4)


def test_summary_of_seconds():
    assert pt.summary(A) == {"median_s": 4.0, "min_s": 2.0, "max_s": 9.0, "n": 3}
    assert pt.median([1.0, 2.0, 3.0, 10.0]) == 2.5


def test_interleaved_runs_the_candidates_in_rounds():
    calls = []
    cands = {"x": lambda: calls.append("x"), "y": lambda: calls.append("y")}
    times = pt.interleaved(cands, rounds=3)
    assert calls == ["x", "y"] * 3 and [len(t) for t in times.values()] == [3, 3]
    calls.clear()  # a spent budget stops after min_rounds
    pt.interleaved(cands, rounds=10, budget_s=0.0, min_rounds=2)
    assert calls == ["x", "y"] * 2


def test_limit_table_rows_are_ratios_and_extra_milliseconds_per_chunk():
    """psmc 30 ms, limit 20 ms over P = 5 chunks: extra (30 - 20) / 5 = +2.00 ms per chunk; the
    "/ limit" column is the stored median ratio, printed to 3 decimals; goal 1.05 is not met."""
    times = {"limit": pt.summary([0.02, 0.021, 0.019]), "psmc": pt.summary([0.03, 0.031, 0.029])}
    r = {"num_particles": 8, "horizon": 5, "policies": {"random": {
        "times": times, "ratio_to_limit": {"limit": 1.0, "psmc": 1.5}, "load_average": 1.0}}}
    lines = report._limit_md(r)
    rows = {c[0]: c for c in ([x.strip() for x in line.strip("|").split("|")] for line in lines
                              if line.startswith("| limit |") or line.startswith("| psmc |"))}
    assert rows["psmc"] == ["psmc", "30.0", "1.500", "+2.00"]
    assert rows["limit"] == ["limit", "20.0", "1.000", "+0.00"]
    assert "psmc / limit = **1.500** (goal <= 1.05: NOT met)" in lines
