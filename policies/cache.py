"""On-disk cache of trained chunk policies: ``<stem>.npz`` (weights) + ``<stem>.json`` (config,
data hash, training info). No pickle: ``np.load(..., allow_pickle=False)``; writes are atomic
(temporary file + ``os.replace``) so a killed run never leaves a half-written cache entry.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import jax.numpy as jnp  # noqa: F401
import numpy as np

from policies.binned import BinnedChunkPolicy, make_policy


def ensure_cache_dir(cache_dir: str | os.PathLike) -> Path:
    """``cache_dir``, created if missing. Called before a training starts, so that a folder that cannot be
    made (a file in the way, no permission) is an error naming ``cache_dir`` before minutes of work, not after."""
    path = Path(cache_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OSError(f"cache_dir: cannot create the cache folder {str(path)!r} ({err})") from err
    return path


def save_policy(stem: str | os.PathLike, policy: BinnedChunkPolicy, meta: dict) -> tuple[Path, Path]:
    """Write ``stem.npz`` and ``stem.json``; returns both paths. ``meta`` must be JSON-serialisable."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"params/{k}": np.asarray(v) for k, v in policy.params.items()}
    arrays["action_low"] = np.asarray(policy.action_low)
    arrays["action_high"] = np.asarray(policy.action_high)
    fine = policy.fine_index
    arrays["fine_index"] = np.zeros(0, np.int32) if fine is None else np.asarray(fine, np.int32)
    npz, js = stem.with_suffix(".npz"), stem.with_suffix(".json")
    tmp = stem.with_name(stem.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, npz)
    with open(tmp, "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)
    os.replace(tmp, js)  # the JSON lands last: its presence marks a complete entry
    return npz, js


def load_policy(stem: str | os.PathLike) -> tuple[BinnedChunkPolicy, dict]:
    """Read ``stem.npz`` + ``stem.json``. FileNotFoundError if either is missing."""
    stem = Path(stem)
    npz, js = stem.with_suffix(".npz"), stem.with_suffix(".json")
    if not (npz.exists() and js.exists()):
        raise FileNotFoundError(f"stem: no cached policy at {stem} (.npz and .json)")
    with open(js) as f:
        meta = json.load(f)
    with np.load(npz, allow_pickle=False) as data:
        params = {k.split("/", 1)[1]: jnp.asarray(data[k]) for k in data.files if k.startswith("params/")}
        fine = data["fine_index"] if "fine_index" in data.files else ()  # absent for heads without fine features
        policy = make_policy(params, data["action_low"], data["action_high"], fine)
    return policy, meta
