"""One validator for the training configurations (toy / ManiSkill / Meta-World policies, the learned
world model): each field is checked by kind, and the first offending field is named in the
``ValueError`` before any work starts. ``CacheFolderError``: their cache folder cannot be made
(``policies.cache.ensure_cache_dir``, also before any work). ``positive_int`` / ``seed_int`` / ``real_in``: the
argparse types of bench's and policies' command lines. No JAX here: the command line imports it."""
from __future__ import annotations

import argparse
import math
from typing import Any, Iterable


MAX_SEED = 2**32 - 1  # JAX's PRNGKey keeps a seed's low 32 bits (2**32 would be seed 0); numpy refuses seeds < 0


class CacheFolderError(OSError):
    """A cache folder that cannot be made (a file in the way, no permission); raised before any training."""


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_fields(config: Any, *, positive_ints: Iterable[str] = (), nonnegative_ints: Iterable[str] = (),
                 seeds: Iterable[str] = (), nonnegative_numbers: Iterable[str] = (),
                 positive_numbers: Iterable[str] = (), bools: Iterable[str] = (),
                 optional_positive_ints: Iterable[str] = ()) -> None:
    """Checks the named fields of ``config`` (a dataclass instance): positive_ints >= 1,
    nonnegative_ints >= 0, seeds an int in [0, MAX_SEED], nonnegative_numbers finite >= 0,
    positive_numbers finite > 0, bools a bool, optional_positive_ints None or an int >= 1."""
    rules = ((optional_positive_ints, "None or a positive int", lambda v: v is None or (_is_int(v) and v >= 1)),
             (positive_ints, "a positive int", lambda v: _is_int(v) and v >= 1),
             (nonnegative_ints, "an int >= 0", lambda v: _is_int(v) and v >= 0),
             (seeds, "an int in [0, 2**32 - 1]", lambda v: _is_int(v) and 0 <= v <= MAX_SEED),
             (nonnegative_numbers, "a finite number >= 0", lambda v: _is_finite(v) and v >= 0),
             (positive_numbers, "a finite number > 0", lambda v: _is_finite(v) and v > 0),
             (bools, "a bool", lambda v: isinstance(v, bool)))
    for names, what, ok in rules:
        for f in names:
            v = getattr(config, f)
            if not ok(v):
                raise ValueError(f"{f}: expected {what}, got {v!r}")


# ---- the command lines' argparse types (bench's and policies'): argparse names the option in the error

def positive_int(minimum: int = 1, maximum: int | None = None):
    """An argparse type: an int >= ``minimum`` (default 1) and <= ``maximum`` (if given); argparse's error
    names the option ("argument --episodes: must be >= 1, got 0")."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum}, got {value}")
        return value
    return parse


def seed_int():
    """An argparse type: a seed in [0, MAX_SEED] (a negative --seed failed only at the report,
    in numpy's seed sequence; 2**32 gave seed 0's episodes)."""
    return positive_int(0, MAX_SEED)


def real_in(low: float, high: float, low_open: bool = False):
    """An argparse type: a finite number in [low, high] (``low_open``: (low, high])."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not (math.isfinite(value) and (value > low if low_open else value >= low) and value <= high):
            lo, hi = "(" if low_open else "[", "]" if math.isfinite(high) else ")"
            raise argparse.ArgumentTypeError(f"must lie in {lo}{low:g}, {high:g}{hi}, got {text!r}")
        return value
    return parse
