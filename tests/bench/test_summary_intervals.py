"""The axis, OOD-average, latency and paired-difference intervals of bench.summary on constructed
records whose true values are known (paper.md Tables A2-A5 conventions: an axis is the plain mean of
its settings, the OOD average the mean of the OOD axes, latency the ratio of mean wall clocks to
the baseline's in the same setting, averaged over settings like the other metrics)."""
import numpy as np
import pytest

from bench.summary import summarize

AXES = {"training": ["t"], "vision": ["v1", "v2", "v3"], "semantic": ["s1"]}
P = {"t": 0.5, "v1": 0.1, "v2": 0.1, "v3": 0.9, "s1": 0.9}      # baseline success probability
Q = 0.5                                                           # psmc also succeeds w.p. Q where it failed
N = {"t": 40, "v1": 40, "v2": 40, "v3": 120, "s1": 60}           # unequal: weights by count would show
R = {"t": 2.0, "v1": 2.0, "v2": 3.0, "v3": 5.0, "s1": 4.0}       # true latency ratio per setting


def _axis(d, a):
    return float(np.mean([d[s] for s in AXES[a]]))


GAIN = {s: (1 - P[s]) * Q for s in P}  # true psmc - baseline success difference per setting
TRUTH = {
    ("axis", "vision", "success_once"): _axis(P, "vision"),  # 0.367 (count-weighted: 0.633)
    ("ood", None, "success_once"): (_axis(P, "vision") + P["s1"]) / 2,  # 0.633 (setting-balanced: 0.5)
    ("diff_axis", "vision", "success_once"): _axis(GAIN, "vision"),
    ("diff_ood", None, "success_once"): (_axis(GAIN, "vision") + GAIN["s1"]) / 2,
    ("setting", "v3", "latency"): R["v3"],
    ("axis", "vision", "latency"): _axis(R, "vision"),
    ("ood", None, "latency"): (_axis(R, "vision") + R["s1"]) / 2,
}


def _cells(rng, noise):
    """Baseline success ~ Bernoulli(P[s]); psmc succeeds where the baseline did, and else w.p. Q
    (paired, same episodes); baseline wall ~ U(1, 3), psmc wall = R[s] * baseline wall + noise N(0,
    noise^2), so that the ratio of mean wall clocks is R[s] in expectation."""
    cells = {}
    for s, n in N.items():
        once = (rng.random(n) < P[s]).astype(float)
        once_psmc = np.maximum(once, (rng.random(n) < Q).astype(float))
        wall = rng.uniform(1.0, 3.0, n)
        wall_psmc = R[s] * wall + noise * rng.standard_normal(n)
        for m, o, w in (("baseline", once, wall), ("psmc", once_psmc, wall_psmc)):
            cells[(s, m)] = {"episode": np.arange(n), "success_once": o, "success_at_end": o,
                             "actions": 80.0 - 40.0 * o, "wall_s": w}
    return cells


def _estimate(summ, kind, name, metric):
    if kind == "axis":
        return summ.axes[name]["psmc" if metric == "latency" else "baseline"][metric]
    if kind == "ood":
        return summ.ood_average["psmc" if metric == "latency" else "baseline"][metric]
    if kind == "setting":
        return summ.settings[name]["psmc"][metric]
    if kind == "diff_axis":
        return summ.differences["axes"][name]["psmc"][metric]
    return summ.differences["ood_average"]["psmc"][metric]


def test_axis_ood_latency_and_difference_intervals_cover_the_known_values():
    """400 independent data sets of the model above, a 95% interval each (400 resamples): the
    fraction that covers the true value. Measured over 2000 data sets (same model, other keys), the
    coverage of the seven targets lies in [0.934, 0.948] (the percentile bootstrap under-covers
    slightly at n = 40). Over 400 data sets the count is Binomial(400, c), sd <= 0.012, so
    [0.895, 0.985] holds the correct coverage by > 3 sd on both sides. Caught (planted in a copy):
    axis weights by episode count (coverage 0), pooled resampling of an axis (strata ignored:
    intervals too wide, coverage ~0.998), latency numerator and denominator resampled with
    different draws (unpaired: coverage 1.0)."""
    rng = np.random.default_rng(2024)
    hits = {k: 0 for k in TRUTH}
    datasets = 400
    for i in range(datasets):
        summ = summarize(_cells(rng, noise=0.3), AXES, ["baseline", "psmc"], num_resamples=400, seed=i)
        for key, truth in TRUTH.items():
            est = _estimate(summ, *key)
            hits[key] += est.low <= truth <= est.high
    coverage = {key: h / datasets for key, h in hits.items()}
    for key, c in coverage.items():
        assert 0.895 <= c <= 0.985, (key, coverage)


def test_latency_is_a_paired_ratio():
    """psmc's wall clock is exactly R[s] times the baseline's on every episode, while the baseline's
    varies threefold: paired resampling (the same episodes in numerator and denominator) gives the
    ratio R[s] in every replicate, so every latency interval has zero width: the setting's R[s], the
    axis mean of R (10/3 for vision), the axis-balanced OOD average ((10/3 + 4) / 2). Unpaired draws
    would spread the ratio by +-7% to +-13% (CV of a mean of U(1, 3) over 40-120 episodes)."""
    cells = _cells(np.random.default_rng(0), noise=0.0)
    summ = summarize(cells, AXES, ["baseline", "psmc"], num_resamples=500)
    for s in N:
        lat = summ.settings[s]["psmc"]["latency"]
        assert (lat.value, lat.low, lat.high) == pytest.approx((R[s],) * 3, rel=1e-12)
        base = summ.settings[s]["baseline"]["latency"]
        assert (base.value, base.low, base.high) == (1.0, 1.0, 1.0)
    for est, truth in ((summ.axes["vision"]["psmc"]["latency"], 10 / 3),
                       (summ.ood_average["psmc"]["latency"], (10 / 3 + 4) / 2)):
        assert (est.value, est.low, est.high) == pytest.approx((truth,) * 3, rel=1e-12)
    # the counts behind the axis and OOD rows are the settings' episodes
    assert summ.axes["vision"]["psmc"]["latency"].n == 200
    assert summ.ood_average["psmc"]["latency"].n == 260


def test_summary_json_round_trip_and_its_splits():
    """summary.json is the Summary (``to_json``) and reads back as the same Summary (``from_json``:
    the same estimates, the axis order kept although JSON objects are written with sorted keys); its
    splits are each axis in order, then the OOD average, whose values and paired differences are the
    Summary's own blocks."""
    import json

    from bench.summary import OOD_AVERAGE, Summary

    summ = summarize(_cells(np.random.default_rng(1), noise=0.3), AXES, ["baseline", "psmc"], num_resamples=50)
    text = json.dumps(summ.to_json(), sort_keys=True)
    back = Summary.from_json(json.loads(text))
    assert back == summ
    assert list(back.axis_settings) == ["training", "vision", "semantic"]
    assert back.split_keys() == ["training", "vision", "semantic", OOD_AVERAGE]
    assert back.values(OOD_AVERAGE) is back.ood_average and back.values("vision") is back.axes["vision"]
    assert back.paired(OOD_AVERAGE)["psmc"]["success_once"] == summ.differences["ood_average"]["psmc"]["success_once"]
    training_only = summarize({k: v for k, v in _cells(np.random.default_rng(1), 0.3).items() if k[0] == "t"},
                              {"training": ["t"]}, ["baseline", "psmc"], num_resamples=20)
    assert training_only.split_keys() == ["training"]  # no OOD axis: no OOD average
