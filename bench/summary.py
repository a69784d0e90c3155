"""Per-setting, per-axis and OOD-average metrics with bootstrap intervals (paper.md Tables A2-A5).

Axis values are the mean over the axis's settings of the per-setting values (as in the paper:
e.g. "Vision avg." is the plain mean of its five rows); the OOD average is axis-balanced: the mean
over the OOD axes of the axis values. Latency is the ratio of a method's mean per-episode wall clock
to the baseline's in the same setting; axis latency is the mean of the per-setting ratios.
"""
from __future__ import annotations

import zlib
from typing import Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from bench.bootstrap import Estimate, bootstrap_mean, percentile_interval, resample_indices
from bench.metrics import METRICS
from bench.names import TRAINING_AXIS

OOD_AVERAGE = "ood_average"


def ood_axes(axis_settings: Iterable[str]) -> list[str]:
    """The axes the OOD average is over: every axis but the training axis, in the given order."""
    return [a for a in axis_settings if a != TRAINING_AXIS]


def settings_of_split(axis_settings: Mapping, split: str) -> list[str]:
    """The settings a split is over, in table order: an axis's own; ``OOD_AVERAGE``'s, every OOD axis's."""
    axes = ood_axes(axis_settings) if split == OOD_AVERAGE else [split]
    return [s for a in axes for s in axis_settings.get(a, ())]


class Summary(NamedTuple):
    """Estimates keyed [name][method][metric] -> Estimate | None (None: not available)."""

    methods: tuple[str, ...]
    settings: dict      # setting -> method -> metric -> Estimate | None
    axes: dict          # axis -> method -> metric -> Estimate | None
    ood_average: dict   # method -> metric -> Estimate | None
    axis_settings: dict  # axis -> tuple of settings (those present in the run)
    counts: dict        # setting -> method -> number of episodes
    baseline: str | None
    # method - baseline, paired over the same episodes: {"settings": s -> m -> metric, "axes": a -> m ->
    # metric, "ood_average": m -> metric} -> Estimate | None (None: the episodes are not the same ones)
    differences: dict = {}

    def split_keys(self) -> list[str]:
        """The report's splits, in table order: each axis (the training axis as the run lists it), then
        ``OOD_AVERAGE`` when there is an OOD axis."""
        keys = list(self.axis_settings)
        return keys + [OOD_AVERAGE] if ood_axes(keys) else keys

    def split_settings(self, split: str) -> list[str]:
        """``settings_of_split`` of this summary's axes."""
        return settings_of_split(self.axis_settings, split)

    def values(self, split: str) -> dict:
        """method -> metric -> Estimate | None of one split (an axis or ``OOD_AVERAGE``)."""
        return self.ood_average if split == OOD_AVERAGE else self.axes.get(split, {})

    def paired(self, split: str) -> dict:
        """method -> metric -> Estimate | None of method - baseline on one split (empty: no baseline)."""
        diffs = self.differences or {}
        return diffs.get(OOD_AVERAGE, {}) if split == OOD_AVERAGE else diffs.get("axes", {}).get(split, {})

    def to_json(self) -> dict:
        """The summary as JSON (summary.json's estimates, with the axis order kept: JSON objects are
        written with sorted keys); ``from_json`` reads it back."""
        diffs = self.differences or {}
        return {
            "methods": list(self.methods),
            "baseline": self.baseline,
            "axis_settings": {a: list(ss) for a, ss in self.axis_settings.items()},
            "axis_order": list(self.axis_settings),
            "settings": {s: _block_json(d) for s, d in self.settings.items()},
            "axes": {a: _block_json(d) for a, d in self.axes.items()},
            "ood_average": _block_json(self.ood_average),
            "counts": self.counts,
            "training_axis": TRAINING_AXIS,
            "differences_to_baseline": {
                "settings": {s: _block_json(d) for s, d in diffs.get("settings", {}).items()},
                "axes": {a: _block_json(d) for a, d in diffs.get("axes", {}).items()},
                "ood_average": _block_json(diffs.get(OOD_AVERAGE, {})),
            },
        }

    @classmethod
    def from_json(cls, data: Mapping) -> "Summary":
        """The Summary of a summary.json (``to_json``'s keys; other keys, e.g. the run's profile, are ignored)."""
        if "axis_order" not in data:
            raise ValueError("summary.json of an older format (no axis_order): rebuild it with the run's --report-only")
        order = data["axis_order"]
        diffs = data.get("differences_to_baseline") or {}
        return cls(
            methods=tuple(data["methods"]),
            settings={s: _block_from_json(d) for s, d in data["settings"].items()},
            axes={a: _block_from_json(data["axes"][a]) for a in order if a in data["axes"]},
            ood_average=_block_from_json(data.get("ood_average", {})),
            axis_settings={a: tuple(data["axis_settings"][a]) for a in order},
            counts={s: dict(by_m) for s, by_m in data.get("counts", {}).items()},
            baseline=data.get("baseline"),
            differences={"settings": {s: _block_from_json(d) for s, d in diffs.get("settings", {}).items()},
                         "axes": {a: _block_from_json(d) for a, d in diffs.get("axes", {}).items()},
                         OOD_AVERAGE: _block_from_json(diffs.get("ood_average", {}))} if diffs else {},
        )


def estimate_json(e: Estimate | None) -> dict | None:
    """An Estimate as summary.json writes it ({"value", "low", "high", "n"}; None stays None)."""
    return None if e is None else {"value": e.value, "low": e.low, "high": e.high, "n": e.n}


def _block_json(by_method: Mapping) -> dict:
    return {m: {k: estimate_json(e) for k, e in d.items()} for m, d in by_method.items()}


def _block_from_json(by_method: Mapping) -> dict:
    return {m: {k: None if e is None else Estimate(e["value"], e["low"], e["high"], e["n"]) for k, e in d.items()}
            for m, d in by_method.items()}


def _setting_seed(seed: int, setting: str) -> list[int]:
    return [int(seed), zlib.crc32(setting.encode())]


def _cell_replicates(cells: Mapping, setting: str, methods: Sequence[str], baseline: str | None,
                     num_resamples: int, seed: int) -> dict:
    """method -> metric -> (point float, replicates float[B]) for one setting (paired draws)."""
    rng = np.random.default_rng(_setting_seed(seed, setting))
    present = [m for m in methods if (setting, m) in cells and cells[(setting, m)]["episode"].size]
    timed = {m: np.isfinite(cells[(setting, m)]["wall_s"]) for m in present}  # batched episodes: NaN
    sizes = {cells[(setting, m)]["episode"].size for m in present}
    sizes |= {int(t.sum()) for t in timed.values() if 0 < t.sum() < t.size}
    draws = {n: resample_indices(rng, n, num_resamples) for n in sorted(sizes)}
    out: dict = {}
    walls = {}
    for m in present:
        arr = cells[(setting, m)]
        idx = draws[arr["episode"].size]
        out[m] = {k: (float(arr[k].mean()), bootstrap_mean(arr[k], idx))
                  for k in ("success_once", "success_at_end", "actions")}
        if timed[m].any():  # latency from the episodes with a wall clock of their own (serially run)
            wall = arr["wall_s"][timed[m]]
            walls[m] = (float(wall.mean()), bootstrap_mean(wall, draws[wall.size]))
    if baseline in walls:  # a method without a serially run episode gets no latency
        base_point, base_reps = walls[baseline]
        for m, (point, reps) in walls.items():
            out[m]["latency"] = (1.0, np.ones_like(reps)) if m == baseline else (point / base_point, reps / base_reps)
    return out


def _estimate(point: float, reps: np.ndarray, n: int, level: float) -> Estimate:
    low, high = percentile_interval(reps, level)
    return Estimate(point, low, high, n)


DIFFERENCE_METRICS = ("success_once", "success_at_end", "actions")


def _setting_estimates(per_setting: Mapping, methods: Sequence[str], metrics: Sequence[str], counts: Mapping,
                       level: float) -> dict:
    """s -> m -> metric -> Estimate | None from per_setting[s][m][k] = (point, replicates)."""
    return {s: {m: {k: (_estimate(*by_method[m][k], counts[s][m], level)
                        if m in by_method and k in by_method[m] else None)
                    for k in metrics} for m in methods}
            for s, by_method in per_setting.items()}


def _aggregate(per_setting: Mapping, axis_settings: Mapping, methods: Sequence[str], metrics: Sequence[str],
               counts: Mapping, level: float) -> tuple[dict, dict]:
    """Axis estimates (plain means of their settings' values, per bootstrap replicate) and the
    axis-balanced OOD average (the plain mean of the OOD axes' values), from per_setting[s][m][k] =
    (point, replicates)."""

    def mean(parts, n):  # (point, replicates) and Estimate of the mean of parts; None if one is missing
        if not parts or any(p is None for p in parts):
            return None, None
        point, reps = float(np.mean([p[0] for p in parts])), np.mean([p[1] for p in parts], axis=0)
        return (point, reps), _estimate(point, reps, n, level)

    def episodes(m, settings):
        return sum(counts[s].get(m, 0) for s in settings)

    axis_reps = {a: {m: {} for m in methods} for a in axis_settings}
    axes_est = {a: {m: {} for m in methods} for a in axis_settings}
    for a, ss in axis_settings.items():
        for m in methods:
            for k in metrics:
                axis_reps[a][m][k], axes_est[a][m][k] = mean([per_setting[s].get(m, {}).get(k) for s in ss],
                                                             episodes(m, ss))
    ood = ood_axes(axis_settings)
    ood_settings = settings_of_split(axis_settings, OOD_AVERAGE)
    ood_est = {m: {k: mean([axis_reps[a][m].get(k) for a in ood], episodes(m, ood_settings))[1]
                   for k in metrics} for m in methods}
    return axes_est, ood_est


def _paired_differences(cells: Mapping, per_setting_reps: Mapping, methods: Sequence[str],
                        baseline: str | None) -> dict:
    """s -> m -> metric -> (point, replicates) of method minus baseline, where both hold the same
    episode indices (same initial states and environment noise, resampled with the same draws)."""
    out: dict = {}
    for s, by_method in per_setting_reps.items():
        out[s] = {}
        if baseline not in by_method:
            continue
        for m in methods:
            if m == baseline or m not in by_method:
                continue
            if not np.array_equal(np.sort(cells[(s, m)]["episode"]), np.sort(cells[(s, baseline)]["episode"])):
                continue
            out[s][m] = {k: (by_method[m][k][0] - by_method[baseline][k][0],
                             by_method[m][k][1] - by_method[baseline][k][1]) for k in DIFFERENCE_METRICS}
    return out


def summarize(cells: Mapping, axes: Mapping[str, Sequence[str]], methods: Sequence[str],
              baseline: str | None = "baseline", num_resamples: int = 2000, level: float = 0.95,
              seed: int = 0) -> Summary:
    """Builds the Summary from ``cells``: (setting, method) -> ``metrics.episode_arrays`` output.

    ``axes``: axis -> settings (the run's selection, in table order); settings with no episodes for
    any method are dropped. A method lacking a setting of an axis gets None for that axis (and for
    the OOD average when the axis is OOD), never an average over a different set of settings.
    """
    methods = tuple(methods)
    axis_settings = {a: tuple(s for s in ss if any((s, m) in cells for m in methods)) for a, ss in axes.items()}
    axis_settings = {a: ss for a, ss in axis_settings.items() if ss}
    base = baseline if baseline in methods else None
    per_setting_reps = {s: _cell_replicates(cells, s, methods, base, num_resamples, seed)
                        for ss in axis_settings.values() for s in ss}
    counts = {s: {m: int(cells[(s, m)]["episode"].size) for m in methods if (s, m) in cells}
              for s in per_setting_reps}

    settings_est = _setting_estimates(per_setting_reps, methods, METRICS, counts, level)
    axes_est, ood_est = _aggregate(per_setting_reps, axis_settings, methods, METRICS, counts, level)
    diff_reps = _paired_differences(cells, per_setting_reps, methods, base)
    diff_methods = tuple(m for m in methods if m != base) if base else ()
    diff_settings = _setting_estimates(diff_reps, diff_methods, DIFFERENCE_METRICS, counts, level)
    diff_axes, diff_ood = _aggregate(diff_reps, axis_settings, diff_methods, DIFFERENCE_METRICS, counts, level)
    differences = {"settings": diff_settings, "axes": diff_axes, "ood_average": diff_ood}
    return Summary(methods, settings_est, axes_est, ood_est, axis_settings, counts, base, differences)
