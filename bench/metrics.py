"""Per-episode metrics of API.md "Closed-loop benchmark" / paper.md 4.1, from success flags.

An episode record carries ``success``: the per-low-level-step success flags of the executed
episode (length = the episode horizon, 80 for the toy world and the paper) and ``wall_s``, its
wall-clock seconds. Everything in the tables is recomputed from these two fields.

Conventions (printed with every table, see ``CONVENTIONS``):
- success_once: 1 if any step is successful.
- success_at_end: 1 if the last low-level step is successful.
- actions: executed low-level actions up to and including the first successful step (first
  success at step index t counts t + 1); an episode that never succeeds counts the full horizon.
- latency: per-episode wall clock; the tables divide the mean by the baseline method's mean in the
  same setting (warm-up compilation excluded).
"""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

METRICS = ("success_once", "success_at_end", "actions", "latency")
HIGHER_IS_BETTER = {"success_once": True, "success_at_end": True, "actions": False, "latency": False}
METRIC_LABELS = {
    "success_once": "Success@once ↑",
    "success_at_end": "Success@end ↑",
    "actions": "Actions ↓",
    "latency": "Latency ↓",
}

CONVENTIONS = (
    "Success@once: episode successful at any low-level step. "
    "Success@end: successful at the last low-level step. "
    "Actions: executed low-level actions up to and including the first success; "
    "an episode that never succeeds counts the full horizon ({horizon}). "
    "Latency: mean per-episode wall clock divided by the baseline's in the same setting "
    "(warm-up compilation excluded)."
)


def episode_metrics(success: Sequence[bool] | np.ndarray, horizon: int | None = None) -> dict:
    """success_once, success_at_end and actions of one episode from its per-step success flags.

    ``success``: bool[T] per executed low-level step. ``horizon``: the count for an episode that
    never succeeds (defaults to T). Raises ValueError on an empty episode.
    """
    flags = np.asarray(success, dtype=bool).reshape(-1)
    if flags.size == 0:
        raise ValueError("success must hold at least one step, got an empty sequence")
    horizon = flags.size if horizon is None else int(horizon)
    if horizon < flags.size:
        raise ValueError(f"horizon ({horizon}) must be >= the number of steps ({flags.size})")
    hits = np.flatnonzero(flags)
    return {
        "success_once": bool(hits.size > 0),
        "success_at_end": bool(flags[-1]),
        "actions": int(hits[0] + 1) if hits.size else horizon,
    }


def episode_arrays(records: Iterable[Mapping], horizon: int | None = None) -> dict[str, np.ndarray]:
    """Stacks a cell's episode records into float arrays [E] per metric plus ``wall_s`` and ``episode``.

    Records are ordered by episode index so that equal index sets line up across methods
    (paired bootstrap over common random numbers).
    """
    ordered = sorted(records, key=lambda r: int(r["episode"]))
    rows = [episode_metrics(r["success"], r.get("horizon", horizon)) for r in ordered]
    return {
        "episode": np.array([int(r["episode"]) for r in ordered], dtype=np.int64),
        **{k: np.array([row[k] for row in rows], dtype=np.float64)
           for k in ("success_once", "success_at_end", "actions")},
        # NaN for an episode without a wall clock of its own (run in a batch, bench.batched)
        "wall_s": np.array([np.nan if r.get("wall_s") is None else float(r["wall_s"]) for r in ordered],
                           dtype=np.float64),
    }
