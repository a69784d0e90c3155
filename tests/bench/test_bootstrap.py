"""Bootstrap interval sanity: containment, shrinking width, degenerate data, coverage, pairing."""
import numpy as np
import pytest

from bench.bootstrap import mean_interval, percentile_interval, resample_indices
from bench.summary import summarize


def test_interval_contains_mean_and_shrinks_with_more_episodes():
    rng = np.random.default_rng(1)
    small = mean_interval(rng.binomial(1, 0.6, 32), num_resamples=2000, seed=0)
    large = mean_interval(rng.binomial(1, 0.6, 512), num_resamples=2000, seed=0)
    assert small.low <= small.value <= small.high
    assert large.low <= large.value <= large.high
    # width ~ 1/sqrt(n): 16x the episodes gives about 1/4 of the width (loose factor 2 either way)
    ratio = (large.high - large.low) / (small.high - small.low)
    assert 0.125 < ratio < 0.5


def test_constant_data_gives_zero_width():
    est = mean_interval(np.ones(20), num_resamples=100)
    assert (est.value, est.low, est.high) == (1.0, 1.0, 1.0)


def test_coverage_of_a_known_success_rate():
    # 300 independent data sets of 100 Bernoulli(0.7) episodes: a 95% interval should cover 0.7 in
    # about 95% of them (the percentile bootstrap slightly under-covers at n=100, ~94%). The count of
    # covering sets is Binomial(300, ~0.945) with sd ~ 4 sets (1.3%); [0.89, 0.99] is > 4 sd wide.
    rng = np.random.default_rng(7)
    covered = 0
    for i in range(300):
        est = mean_interval(rng.binomial(1, 0.7, 100), num_resamples=1000, seed=i)
        covered += est.low <= 0.7 <= est.high
    assert 0.89 <= covered / 300 <= 0.99


def test_percentile_interval_rejects_bad_input():
    with pytest.raises(ValueError, match="level"):
        percentile_interval(np.arange(5.0), level=1.5)
    with pytest.raises(ValueError, match="replicates"):
        percentile_interval(np.array([]))
    with pytest.raises(ValueError, match="num_episodes"):
        resample_indices(np.random.default_rng(0), 0, 10)


def test_methods_are_resampled_with_the_same_episodes():
    # Two methods with identical per-episode outcomes must get identical intervals (paired draws),
    # and a method that is better on every episode by a constant must have its interval shifted by it.
    rng = np.random.default_rng(3)
    actions = rng.integers(10, 80, 24).astype(float)
    cell = lambda a: {"episode": np.arange(24), "success_once": (a < 60).astype(float),
                      "success_at_end": (a < 40).astype(float), "actions": a, "wall_s": np.ones(24)}
    cells = {("s", "baseline"): cell(actions), ("s", "copy"): cell(actions.copy()), ("s", "better"): cell(actions - 5)}
    summ = summarize(cells, {"training": ["s"]}, ["baseline", "copy", "better"], num_resamples=500)
    b, c, d = (summ.settings["s"][m]["actions"] for m in ("baseline", "copy", "better"))
    assert (b.low, b.high) == (c.low, c.high)
    assert d.low == pytest.approx(b.low - 5) and d.high == pytest.approx(b.high - 5)


# -- stratification over settings (bench/summary.py draws the bootstrap indices per setting) -------

def _cell(values, wall=None):
    values = np.asarray(values, float)
    n = values.size
    return {"episode": np.arange(n), "success_once": values, "success_at_end": values,
            "actions": 80.0 - 40.0 * values, "wall_s": np.ones(n) if wall is None else np.asarray(wall, float)}


def test_episodes_are_resampled_within_their_setting():
    # Each setting's outcomes are constant (all fail / all succeed / all fail, unequal sizes): a
    # bootstrap that resamples within each setting reproduces every setting's mean in every
    # replicate, so the axis (plain mean of 1/3 settings succeeding) and the OOD average have
    # zero-width intervals. Pooling an axis's episodes (strata ignored) mixes the settings and gives
    # width ~ 4 sqrt(p(1-p)/n) ~ 0.14 here; a count-weighted axis gives 0.6 instead of 1/3.
    axes = {"training": ["t"], "vision": ["v1", "v2", "v3"], "semantic": ["s1"]}
    sizes = {"t": 20, "v1": 30, "v2": 20, "v3": 50, "s1": 25}
    value = {"t": 1.0, "v1": 0.0, "v2": 1.0, "v3": 0.0, "s1": 1.0}
    cells = {(s, "baseline"): _cell(np.full(n, value[s])) for s, n in sizes.items()}
    summ = summarize(cells, axes, ["baseline"], num_resamples=500)
    vision = summ.axes["vision"]["baseline"]["success_once"]
    assert (vision.value, vision.low, vision.high) == pytest.approx((1 / 3, 1 / 3, 1 / 3), abs=1e-12)
    ood = summ.ood_average["baseline"]["success_once"]  # axis-balanced: (1/3 + 1) / 2
    assert (ood.value, ood.low, ood.high) == pytest.approx((2 / 3, 2 / 3, 2 / 3), abs=1e-12)


def test_settings_are_resampled_independently():
    # Two settings holding identical episodes: with independent draws per setting (the settings'
    # episodes are independent: their keys differ), the axis mean's replicates have half the
    # variance of one setting's, so its interval is 1/sqrt(2) = 0.71 of the setting's width; the
    # same draws for every setting (the strata's draws tied together) give a ratio of exactly 1.
    # With 4000 replicates each percentile width has a Monte Carlo error of ~3%, so [0.62, 0.80]
    # holds the correct ratio by > 3 errors and excludes 1.
    outcomes = np.random.default_rng(5).binomial(1, 0.5, 60)
    axes = {"training": ["t"], "vision": ["v1", "v2"]}
    cells = {(s, "baseline"): _cell(outcomes) for s in ("t", "v1", "v2")}
    summ = summarize(cells, axes, ["baseline"], num_resamples=4000)
    one = summ.settings["v1"]["baseline"]["success_once"]
    axis = summ.axes["vision"]["baseline"]["success_once"]
    assert axis.value == one.value == pytest.approx(outcomes.mean())
    assert 0.62 < (axis.high - axis.low) / (one.high - one.low) < 0.80


def test_percentile_interval_cuts_half_the_missing_mass_from_each_tail():
    """On the replicates 0, 1, ..., 1000 the q-th percentile is 10 q exactly (no interpolation), so
    the 95% interval is (25, 975) and the 90% one (50, 950) up to float rounding of the tail (2.5):
    by hand, not by np.percentile."""
    reps = np.arange(1001.0)
    assert percentile_interval(reps, 0.95) == pytest.approx((25.0, 975.0), abs=1e-9)
    assert percentile_interval(reps, 0.90) == pytest.approx((50.0, 950.0), abs=1e-9)
    assert percentile_interval(reps[::-1].copy(), 0.5) == pytest.approx((250.0, 750.0), abs=1e-9)  # order of the replicates is irrelevant
