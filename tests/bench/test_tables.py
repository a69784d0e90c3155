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
    assert [t.split(".")[0] for t in titles] == ["Table A2", "Paired differences to the baseline (method - baseline)",
                                                 "Table A3", "Table A4", "Table A5"]
    assert "vision" in titles[2] and "semantic" in titles[3] and "execution" in titles[4]
    a2 = tables[titles[0]]
    assert a2[0] == ["Split", "Metric", "Baseline (0.6)", "Low temp (0.4)", "Power-SMC"]
    body = a2[2:]
    assert len(body) == 4 * 5  # training, 3 OOD axes, OOD average; 4 metrics each
    splits = [r[0] for r in body if r[0]]
    assert splits == ["Training (IND)", "Vision (OOD)", "Semantic (OOD)", "Execution (OOD)",
                      "OOD average (3 axes, axis-balanced)"]
    assert [r[1] for r in body[:4]] == ["Success@once ↑", "Success@end ↑", "Actions ↓", "Latency ↓"]
    a3 = tables[titles[2]][2:]
    assert [r[0] for r in a3 if r[0]] == ["Vision avg.", "Unseen table", "Dynamic noise (weak)"]
    # the header precedes every table
    assert md.count("HEADER: quick scale") == 5
    assert md.count("Episodes per setting and method: 10.") == 5


def test_paired_differences_to_the_baseline():
    """psmc makes 6 fewer actions than the baseline on every episode (same successes): its paired
    difference is exactly -6 with a degenerate interval (bold: it excludes 0), success differences
    are exactly 0; an unpaired cell (other episode indices) gets no difference."""
    cells = _cells()
    summ = summarize(cells, AXES, METHODS, num_resamples=100)
    d = summ.differences
    for split in (d["axes"]["vision"], d["ood_average"], d["settings"]["training"]):
        est = split["psmc"]["actions"]
        assert np.allclose((est.value, est.low, est.high), -6.0, atol=1e-9)
        assert split["psmc"]["success_once"].value == 0.0 and split["lt0.4"]["actions"].value == -3.0
    assert "baseline" not in d["ood_average"]
    rows = _tables(report_markdown(summ, header=""))["Paired differences to the baseline (method - baseline)"]
    assert rows[0] == ["Split", "Metric", "Low temp (0.4) - Baseline (0.6)", "Power-SMC - Baseline (0.6)"]
    actions = [r for r in rows if r[1] == "Actions ↓"]
    assert actions[-1][3] == "**-6.00** [-6.00, -6.00]" and actions[-1][0] == ""
    assert rows[2][2] == "+0.000 [+0.000, +0.000]"  # no difference: not bold
    shifted = dict(cells)
    shifted[("unseen_table", "psmc")] = {**cells[("unseen_table", "psmc")], "episode": np.arange(10, 20)}
    unpaired = summarize(shifted, AXES, METHODS, num_resamples=50).differences
    assert unpaired["settings"]["unseen_table"]["psmc"]["actions"] is None and unpaired["axes"]["vision"]["psmc"]["actions"] is None
    assert unpaired["ood_average"]["psmc"]["actions"] is None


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


def test_best_is_bold_for_every_method_tied_at_the_printed_precision():
    """Actions 40.000 (baseline) and 40.004 (psmc) both print as 40.00: both are the best (bold), the
    third method (45.00) is not; Success@once 0.5 vs 0.5004 prints 0.500 twice: tied too."""
    n = 10
    cells = {}
    for s in ("training", "unseen_table"):
        for m, actions, once in (("baseline", 40.0, 0.5), ("lt0.4", 45.0, 0.2), ("psmc", 40.004, 0.5004)):
            cells[(s, m)] = {"episode": np.arange(n), "success_once": np.full(n, once),
                             "success_at_end": np.full(n, 0.1), "actions": np.full(n, actions), "wall_s": np.ones(n)}
    summ = summarize(cells, {"training": ["training"], "vision": ["unseen_table"]}, METHODS, num_resamples=20)
    rows = _tables(report_markdown(summ, header=""))
    a2 = next(iter(rows.values()))[2:]
    once, actions = a2[0], a2[2]
    assert [c.split(" ")[0] for c in actions[2:]] == ["**40.00**", "45.00", "**40.00**"]
    assert [c.split(" ")[0] for c in once[2:]] == ["**0.500**", "0.200", "**0.500**"]


def test_a_multi_task_setting_row_names_its_task_and_the_setting_in_the_papers_words():
    # Meta-World's settings are "task.setting" in the run folder and "task/setting" in summary.json
    from bench.names import setting_label

    assert setting_label("push-v3.mid_episode_reposition") == "push-v3: Mid-episode object reposition"
    assert setting_label("push-v3/training") == "push-v3: Training (IND)"
    assert setting_label("pick-place-v3.heavy_object") == "pick-place-v3: Heavy object"
    assert setting_label("unseen_table") == "Unseen table"  # single-task names unchanged
