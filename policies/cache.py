"""On-disk checkpoints: ``<stem>.npz`` (arrays) + ``<stem>.json`` (config, data hash, training info),
the one format of every cache (trained chunk policies here, learned world models in
``worldmodels.learned.train``). No pickle: ``np.load(..., allow_pickle=False)``; writes are atomic
(``policies.atomic.atomic_open``, the JSON last) so a killed run never leaves a half-written entry.
``load_or_train_command``: the command line of a policy module that loads its entry or trains it.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from policies.atomic import atomic_open
from policies.binned import BinnedChunkPolicy, make_policy
from policies.validate import CacheFolderError, seed_int


def json_digest(obj) -> str:
    """The first 16 hex digits of the sha256 of ``obj`` as JSON with sorted keys: a cache key (the
    training configs' ``digest``)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def bytes_digest(arrays) -> str:
    """The sha256 (hex) of the arrays' bytes, in order: the provenance of a training set, recorded next
    to the weights trained on it."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def cached(stem: str | os.PathLike, load, expected: dict):
    """``load(stem)`` -> (object, meta) when that entry exists and its meta holds ``expected`` (its config,
    ...: what the cache key digests), else None (a missing or different entry is trained again)."""
    try:
        obj, meta = load(stem)
    except FileNotFoundError:
        return None
    return (obj, meta) if all(meta.get(k) == v for k, v in expected.items()) else None


def ensure_cache_dir(cache_dir: str | os.PathLike) -> Path:
    """``cache_dir``, created if missing. Called before a training starts, so that a folder that cannot be
    made (a file in the way, no permission) is an error naming ``cache_dir`` before minutes of work, not after."""
    path = Path(cache_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CacheFolderError(f"cache_dir: cannot create the cache folder {str(path)!r} ({err})") from err
    return path


def save_checkpoint(stem: str | os.PathLike, arrays: dict, meta: dict) -> tuple[Path, Path]:
    """Write ``stem.npz`` (``arrays``: name -> array) and ``stem.json`` (``meta``, JSON-serialisable),
    each atomically, the JSON last: its presence marks a complete entry. Returns both paths."""
    stem = Path(stem)
    npz, js = stem.with_suffix(".npz"), stem.with_suffix(".json")
    with atomic_open(npz, "wb") as f:
        np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
    with atomic_open(js) as f:
        json.dump(meta, f, indent=2, sort_keys=True)
    return npz, js


def load_checkpoint(stem: str | os.PathLike, what: str = "checkpoint") -> tuple[dict, dict]:
    """(arrays as numpy, meta) of ``stem.npz`` + ``stem.json``; FileNotFoundError naming ``stem`` (and
    ``what`` it should hold) if either is missing."""
    stem = Path(stem)
    npz, js = stem.with_suffix(".npz"), stem.with_suffix(".json")
    if not (npz.exists() and js.exists()):
        raise FileNotFoundError(f"stem: no cached {what} at {stem} (.npz and .json)")
    with open(js) as f:
        meta = json.load(f)
    with np.load(npz, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return arrays, meta


def prefixed(arrays: dict, prefix: str) -> dict:
    """{name: jnp array} of the entries ``prefix/name`` of a checkpoint's arrays."""
    return {k.split("/", 1)[1]: jnp.asarray(v) for k, v in arrays.items() if k.startswith(prefix + "/")}


def save_policy(stem: str | os.PathLike, policy: BinnedChunkPolicy, meta: dict) -> tuple[Path, Path]:
    """Write ``stem.npz`` and ``stem.json``; returns both paths. ``meta`` must be JSON-serialisable."""
    fine = policy.fine_index
    arrays = {**{f"params/{k}": v for k, v in policy.params.items()},
              "action_low": policy.action_low, "action_high": policy.action_high,
              "fine_index": np.zeros(0, np.int32) if fine is None else np.asarray(fine, np.int32)}
    return save_checkpoint(stem, arrays, meta)


def load_policy(stem: str | os.PathLike) -> tuple[BinnedChunkPolicy, dict]:
    """Read ``stem.npz`` + ``stem.json``. FileNotFoundError if either is missing."""
    arrays, meta = load_checkpoint(stem, "policy")
    policy = make_policy(prefixed(arrays, "params"), arrays["action_low"], arrays["action_high"], arrays["fine_index"])
    return policy, meta


def load_or_train_command(prog: str, what: str, load_or_train, config_type, default_cache_dir: str,
                          argv=None) -> int:
    """The command line of a simulator policy module (``python -m policies.maniskill_policy``, ...): the
    policy of ``config_type(seed=--seed)`` from ``--cache-dir``, trained and cached there when absent
    (``load_or_train(cache_dir, config, verbose=True)``); prints its training record (JSON)."""
    parser = argparse.ArgumentParser(prog=prog, description=f"Load the {what} from --cache-dir, or train it "
                                     "(minutes: demonstrations, BC, DAgger) and cache it there; print its "
                                     "training record (JSON).")
    parser.add_argument("--cache-dir", default=default_cache_dir, metavar="DIR",
                        help=f"the policy cache (.npz + JSON; default {default_cache_dir})")
    parser.add_argument("--seed", type=seed_int(), default=0, help="training seed, 0 .. 2**32-1 (default 0)")
    args = parser.parse_args(argv)
    _, meta = load_or_train(args.cache_dir, config_type(seed=args.seed), verbose=True)
    print(json.dumps(meta, indent=1))
    return 0
