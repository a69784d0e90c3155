"""Timing helpers of ``python -m bench perf``: warm, compile-excluded, interleaved medians.

Every timed call ends with ``jax.block_until_ready`` (JAX dispatch is asynchronous), the first
call of each compiled function is excluded (``compile_and_warm``), and the candidates of one
comparison are run in interleaved rounds (A, B, C, A, B, C, ...) so that a load spike from other
processes on the shared cores hits all of them alike; the report quotes medians of the per-round
times and of the per-round ratios.
"""
from __future__ import annotations

import os
import resource
import statistics
import time
from typing import Any, Callable

import jax


def block(x: Any) -> Any:
    """Waits for every array leaf of ``x`` (works for numpy / torch results too: no-op there)."""
    return jax.block_until_ready(x)


def timed_call(fn: Callable[[], Any]) -> float:
    """Seconds for one call of ``fn`` including ``block_until_ready`` of its result."""
    t0 = time.perf_counter()
    block(fn())
    return time.perf_counter() - t0


def compile_and_warm(jitted, *args) -> tuple[Any, dict]:
    """AOT-compiles ``jitted`` for ``args``; returns (compiled callable, timings and memory).

    ``trace_s`` / ``lower_s`` / ``compile_s`` split the cold compile; ``first_call_s`` is the first
    run of the compiled program (excluded from every timing); ``memory`` is XLA's
    ``memory_analysis()`` in bytes (arguments, outputs, temporaries).
    """
    t0 = time.perf_counter()
    traced = jitted.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    first = timed_call(lambda: compiled(*args))
    return compiled, {"trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2,
                      "total_compile_s": t3 - t0, "first_call_s": first, "memory": memory_stats(compiled)}


def memory_stats(compiled) -> dict:
    """XLA's compiled memory analysis in bytes (``{}`` when the backend gives none)."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - some backends do not implement it
        return {}
    if m is None:
        return {}
    out = {k: int(getattr(m, k)) for k in ("argument_size_in_bytes", "output_size_in_bytes",
                                              "temp_size_in_bytes", "alias_size_in_bytes")
           if hasattr(m, k)}
    out["peak_estimate_bytes"] = (out.get("argument_size_in_bytes", 0) + out.get("output_size_in_bytes", 0)
                                  + out.get("temp_size_in_bytes", 0) - out.get("alias_size_in_bytes", 0))
    return out


def interleaved(candidates: dict[str, Callable[[], Any]], rounds: int,
                budget_s: float | None = None, min_rounds: int = 3) -> dict[str, list[float]]:
    """Per-round seconds of each candidate, run in interleaved rounds (all warm already).

    Stops after ``rounds`` rounds, or earlier once ``budget_s`` seconds are spent and at least
    ``min_rounds`` rounds are done.
    """
    times: dict[str, list[float]] = {name: [] for name in candidates}
    start = time.perf_counter()
    for r in range(rounds):
        for name, fn in candidates.items():
            times[name].append(timed_call(fn))
        if budget_s is not None and r + 1 >= min_rounds and time.perf_counter() - start > budget_s:
            break
    return times


def median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def median_ratio(num: list[float], den: list[float]) -> float:
    """Median over rounds of num[r] / den[r] (interleaved pairs)."""
    return float(statistics.median([a / b for a, b in zip(num, den)]))


def summary(xs: list[float]) -> dict:
    """Median, min, max and count of a list of seconds."""
    return {"median_s": median(xs), "min_s": float(min(xs)), "max_s": float(max(xs)), "n": len(xs)}


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far (bytes; ru_maxrss is KiB on Linux)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def load_average() -> float:
    """1-minute load average (other sessions on the shared cores show up here)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return float("nan")
