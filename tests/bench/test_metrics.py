"""Metric definitions (API.md "Closed-loop benchmark") on hand-made episode records, and the
axis / OOD averaging of paper.md Table A2 on hand-made cells (exact arithmetic, no tolerance
beyond float rounding)."""
import numpy as np
import pytest

from bench.metrics import episode_arrays, episode_metrics
from bench.summary import summarize

H = 80


def flags(*on, horizon=H):
    out = np.zeros(horizon, dtype=bool)
    for i in on:
        out[i] = True
    return out


def test_never_successful_counts_full_horizon():
    m = episode_metrics(flags(), H)
    assert m == {"success_once": False, "success_at_end": False, "actions": H}


def test_transient_success_counts_once_not_at_end():
    m = episode_metrics(flags(20, 21, 22), H)  # success at steps 20-22 then lost (knocked out)
    assert m["success_once"] and not m["success_at_end"]
    assert m["actions"] == 21  # first success at step index 20: 21 actions executed


def test_success_at_last_step_only():
    m = episode_metrics(flags(H - 1), H)
    assert m == {"success_once": True, "success_at_end": True, "actions": H}


def test_success_at_first_step_counts_one_action():
    assert episode_metrics(flags(0), H)["actions"] == 1


def test_shorter_record_uses_given_horizon_for_failures():
    assert episode_metrics([0, 0, 0], horizon=80)["actions"] == 80
    with pytest.raises(ValueError, match="horizon"):
        episode_metrics([0, 0, 0], horizon=2)
    with pytest.raises(ValueError, match="success"):
        episode_metrics([])


def record(e, success, wall=1.0):
    return {"episode": e, "success": [int(s) for s in success], "wall_s": wall, "horizon": H}


def test_episode_arrays_order_by_episode_and_average():
    recs = [record(2, flags(9), 3.0), record(0, flags(), 1.0), record(1, flags(30, H - 1), 2.0)]
    arr = episode_arrays(recs)
    assert arr["episode"].tolist() == [0, 1, 2]
    assert arr["success_once"].tolist() == [0, 1, 1]
    assert arr["success_at_end"].tolist() == [0, 1, 0]
    assert arr["actions"].tolist() == [80, 31, 10]
    assert arr["wall_s"].tolist() == [1.0, 2.0, 3.0]


def _cell(once, end, actions, wall):
    n = len(once)
    return {"episode": np.arange(n), "success_once": np.asarray(once, float),
            "success_at_end": np.asarray(end, float), "actions": np.asarray(actions, float),
            "wall_s": np.asarray(wall, float)}


def test_axis_means_ood_average_and_latency_ratio():
    axes = {"training": ["train"], "vision": ["v1", "v2"], "semantic": ["s1"], "execution": ["e1", "e2", "e3"]}
    cells = {}
    rng = np.random.default_rng(0)
    for s in [x for ss in axes.values() for x in ss]:
        for m, scale in (("baseline", 1.0), ("psmc", 3.0)):
            once = rng.integers(0, 2, 8)
            cells[(s, m)] = _cell(once, once * rng.integers(0, 2, 8), rng.integers(1, 81, 8), scale * rng.uniform(1, 2, 8))
    summ = summarize(cells, axes, ["baseline", "psmc"], num_resamples=50)
    for m in ("baseline", "psmc"):
        for k in ("success_once", "success_at_end", "actions"):
            per_axis = {a: np.mean([cells[(s, m)][k].mean() for s in ss]) for a, ss in axes.items()}
            for a in axes:
                assert summ.axes[a][m][k].value == pytest.approx(per_axis[a])
            # axis-balanced: the mean of the three OOD axes, not of the six OOD settings
            assert summ.ood_average[m][k].value == pytest.approx(np.mean([per_axis[a] for a in ("vision", "semantic", "execution")]))
    for s in ("v1", "e3"):
        ratio = cells[(s, "psmc")]["wall_s"].mean() / cells[(s, "baseline")]["wall_s"].mean()
        assert summ.settings[s]["psmc"]["latency"].value == pytest.approx(ratio)
        assert summ.settings[s]["baseline"]["latency"].value == 1.0
    exec_lat = np.mean([summ.settings[s]["psmc"]["latency"].value for s in axes["execution"]])
    assert summ.axes["execution"]["psmc"]["latency"].value == pytest.approx(exec_lat)


def test_missing_cells_give_none_not_a_partial_average():
    axes = {"training": ["train"], "vision": ["v1", "v2"]}
    cells = {(s, "baseline"): _cell([1], [1], [5], [1.0]) for s in ("train", "v1", "v2")}
    cells[("v1", "psmc")] = _cell([1], [0], [7], [2.0])
    summ = summarize(cells, axes, ["baseline", "psmc"], num_resamples=20)
    assert summ.settings["v1"]["psmc"]["actions"].value == 7
    assert summ.axes["vision"]["psmc"]["actions"] is None
    assert summ.ood_average["psmc"]["success_once"] is None
    assert summ.settings["train"]["psmc"]["success_once"] is None


def test_no_baseline_means_no_latency():
    cells = {("train", "psmc"): _cell([1, 0], [1, 0], [5, 80], [1.0, 2.0])}
    summ = summarize(cells, {"training": ["train"]}, ["psmc"], num_resamples=20)
    assert summ.settings["train"]["psmc"]["latency"] is None
    assert summ.settings["train"]["psmc"]["actions"].value == 42.5


def test_axis_and_ood_estimates_count_the_episodes_of_their_settings():
    """Estimate.n (summary.json's "n") of a setting is its episodes, of an axis the sum over its
    settings, of the OOD average the sum over the OOD axes' settings only (not the training setting):
    sums of the constructed cell sizes by hand."""
    sizes = {"train": 7, "v1": 3, "v2": 5, "s1": 4}
    axes = {"training": ["train"], "vision": ["v1", "v2"], "semantic": ["s1"]}
    cells = {(s, m): _cell([1] * n, [0] * n, [10] * n, [1.0] * n) for s, n in sizes.items()
             for m in ("baseline", "psmc")}
    summ = summarize(cells, axes, ["baseline", "psmc"], num_resamples=20)
    assert summ.settings["v2"]["psmc"]["actions"].n == 5
    assert summ.axes["vision"]["psmc"]["success_once"].n == 3 + 5
    assert summ.axes["training"]["baseline"]["latency"].n == 7
    assert summ.ood_average["psmc"]["actions"].n == 3 + 5 + 4
    assert summ.differences["ood_average"]["psmc"]["actions"].n == 3 + 5 + 4
