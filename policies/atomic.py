"""``atomic_open``: the one way the project writes a file that a kill must never leave half-written (run folders'
episodes and reports, plots, cache checkpoints, model-quality reports). No JAX here: the command lines import it."""
from __future__ import annotations

import contextlib
import os


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w"):
    """A file to write ``path`` through (``mode`` "w" or "wb"): a temporary ``.<name>.tmp<pid>`` in the same folder,
    flushed to disk and renamed to ``path`` when the block ends (``os.replace`` is atomic on POSIX), so a reader or a
    kill never sees half a file; a block that raises leaves ``path`` as it was (and the temporary, which a run folder
    removes when it is next opened)."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = os.fspath(path)
    folder = os.path.dirname(path) or "."
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, f".{os.path.basename(path)}.tmp{os.getpid()}")
    with open(tmp, mode) as f:
        yield f
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
