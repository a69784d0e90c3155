"""Percentile bootstrap intervals over episodes (95% by default).

Within a setting, every method's episodes are resampled with the SAME index draws when the methods
have the same number of episodes (they then hold the same episode indices, i.e. the same initial
states and environment noise: common random numbers), so comparisons and the latency ratio are
paired. Across settings the draws are independent (a stratified bootstrap); axis and OOD averages
are averaged per replicate, so their intervals account for every setting's sampling noise.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Estimate(NamedTuple):
    """A point estimate with its bootstrap interval and the number of episodes behind it."""

    value: float
    low: float
    high: float
    n: int


def percentile_interval(replicates: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """(low, high) percentile interval of bootstrap replicates float[B] at the given level."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    reps = np.asarray(replicates, dtype=np.float64)
    if reps.ndim != 1 or reps.size == 0:
        raise ValueError(f"replicates must be a non-empty 1-d array, got shape {reps.shape}")
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(reps, [tail, 100.0 - tail])
    return float(low), float(high)


def resample_indices(rng: np.random.Generator, num_episodes: int, num_resamples: int) -> np.ndarray:
    """int[B, E] indices drawn uniformly with replacement."""
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    if num_resamples < 1:
        raise ValueError(f"num_resamples must be >= 1, got {num_resamples}")
    return rng.integers(0, num_episodes, size=(num_resamples, num_episodes))


def bootstrap_mean(values: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """float[B] means of ``values`` float[E] over the resampled index rows int[B, E]."""
    return np.asarray(values, dtype=np.float64)[indices].mean(axis=1)


def mean_interval(values, num_resamples: int = 2000, level: float = 0.95, seed: int = 0) -> Estimate:
    """Mean of float[E] with its percentile bootstrap interval (a convenience for one cell)."""
    values = np.asarray(values, dtype=np.float64)
    idx = resample_indices(np.random.default_rng(seed), values.size, num_resamples)
    low, high = percentile_interval(bootstrap_mean(values, idx), level)
    return Estimate(float(values.mean()), low, high, int(values.size))
