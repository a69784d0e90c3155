"""Markdown layout of paper.md Tables A2 (axis summary) and A3-A5 (per setting)."""
import numpy as np

from bench.summary import summarize
from bench.tables import report_markdown

AXES = {"training": ["training"], "vision": ["unseen_table", "dynamic_noise_weak"],
        "semantic": ["unseen_objects"], "execution": ["mid_episode_reposition"]}
METHODS = ["baseline", "lt0.4", "psmc"]


def _cells():
    rng = np.random.default_rng(0)
    cells = {}
    for s in [x for ss in AXES.values() for x in ss]:
        a = rng.integers(5, 81, 10).astype(float)
        for i, m in enumerate(METHODS):
            cells[(s, m)] = {"episode": np.arange(10), "success_once": (a < 80).astype(float),
                             "success_at_end": (a < 40).astype(float), "actions": a - 3 * i,
                             "wall_s": np.full(10, 1.0 + i)}
    return cells


def _tables(md):
    """Splits the report into {title: [table rows]}."""
    out, title = {}, None
    for line in md.splitlines():
        if line.startswith("### "):
            title = line[4:]
            out[title] = []
        elif line.startswith("|") and title:
            out[title].append([c.strip() for c in line.strip("|").split("|")])
    return out


def test_axis_summary_and_detail_tables_layout():
    summ = summarize(_cells(), AXES, METHODS, num_resamples=100)
    md = report_markdown(summ, header="HEADER: quick scale, actions count 80 when never successful")
    tables = _tables(md)
    titles = list(tables)
    assert titles[0].startswith("Table A2")
    assert [t.split(".")[0] for t in titles] == ["Table A2", "Table A3", "Table A4", "Table A5"]
    assert "vision" in titles[1] and "semantic" in titles[2] and "execution" in titles[3]
    a2 = tables[titles[0]]
    assert a2[0] == ["Split", "Metric", "Baseline (0.6)", "Low temp (0.4)", "Power-SMC"]
    body = a2[2:]
    assert len(body) == 4 * 5  # training, 3 OOD axes, OOD average; 4 metrics each
    splits = [r[0] for r in body if r[0]]
    assert splits == ["Training (IND)", "Vision (OOD)", "Semantic (OOD)", "Execution (OOD)",
                      "OOD average (3 axes, axis-balanced)"]
    assert [r[1] for r in body[:4]] == ["Success@once ↑", "Success@end ↑", "Actions ↓", "Latency ↓"]
    a3 = tables[titles[1]][2:]
    assert [r[0] for r in a3 if r[0]] == ["Vision avg.", "Unseen table", "Dynamic noise (weak)"]
    # the header precedes every table
    assert md.count("HEADER: quick scale") == 4
    assert md.count("Episodes per setting and method: 10.") == 4


def test_cells_have_intervals_and_best_is_bold():
    summ = summarize(_cells(), AXES, METHODS, num_resamples=100)
    rows = _tables(report_markdown(summ, header=""))
    a2 = next(iter(rows.values()))[2:]
    actions = a2[2]
    assert actions[1] == "Actions ↓"
    # psmc has 3*2 fewer actions on every episode: lowest, bold
    assert actions[4].startswith("**") and not actions[2].startswith("**")
    latency = a2[3]
    assert latency[2].startswith("**1.000**")  # the baseline is fastest here (wall 1 vs 2 vs 3)
    assert latency[4].startswith("3.000")
    for cell in actions[2:]:
        value, interval = cell.replace("**", "").split(" ", 1)
        low, high = (float(x) for x in interval.strip("[]").split(","))
        assert low <= float(value) <= high


def test_missing_method_prints_dash():
    cells = {k: v for k, v in _cells().items() if k != ("unseen_table", "psmc")}
    summ = summarize(cells, AXES, METHODS, num_resamples=50)
    rows = _tables(report_markdown(summ, header=""))
    a2 = next(iter(rows.values()))[2:]
    vision = a2[4:8]
    assert all(r[4] == "—" for r in vision)
    assert "vary from" in report_markdown(summ, header="")
