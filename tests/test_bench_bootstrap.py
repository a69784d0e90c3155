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
