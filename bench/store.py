"""Resumable on-disk results: one JSON file per finished episode, written atomically.

Layout of a run folder::

    DIR/config.json                          what fixes every episode's result (checked on --resume)
    DIR/episodes/<setting>/<method>/<i>.json one finished episode (i zero-padded)
    DIR/sessions.jsonl                       one line per process that ran episodes (machine, warm-up times)
    DIR/.lock                                held (flock) by the process writing into DIR; its pid and host

An episode file is written to a temporary name in the same folder, flushed to disk, then renamed
(``os.replace`` is atomic on POSIX), so a kill at any moment leaves either the whole episode or
nothing; temporary leftovers are ignored and removed. On resume, the episodes on disk are skipped
(never repeated) and only the missing ones run. ``writable_folder`` / ``writable_file``: the argparse types
that refuse an output a run could not write, when its options are parsed.
"""
from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import re
import socket
import tempfile
from typing import Any, Iterable, NamedTuple, Sequence

from policies.atomic import atomic_open

CONFIG_NAME = "config.json"
LOCK_NAME = ".lock"
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


class RunFolderError(ValueError):
    """The output folder cannot be used as asked (existing run without --resume, lock, ...)."""


class ConfigMismatchError(RunFolderError):
    """--resume into a folder whose config.json differs from this run's config."""


def writable_folder(text: str) -> str:
    """An argparse type: a folder the run can write (it exists, or its nearest existing parent is a folder
    where one can be made), else an error naming the option at parsing, before a policy is trained or an
    episode runs. Found out with a probe folder made there and removed at once; nothing else is made."""
    existing = os.path.abspath(text)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise argparse.ArgumentTypeError(f"{text!r} is not a folder" if existing == os.path.abspath(text)
                                         else f"cannot create the folder {text!r}: {existing!r} is a file")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".writable-", dir=existing))
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot create the folder {text!r} ({err.strerror})") from None
    return text


def writable_file(text: str) -> str:
    """An argparse type: a file path (not a folder) in a folder the run can write (``writable_folder``)."""
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    try:
        writable_folder(os.path.dirname(os.path.abspath(text)))
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: {err}") from None
    return text


def write_text_atomic(path: str, text: str) -> None:
    with atomic_open(path) as f:
        f.write(text)


def write_json_atomic(path: str, obj: Any) -> None:
    """``obj`` as compact JSON with sorted keys, streamed through ``atomic_open``."""
    with atomic_open(path) as f:
        json.dump(obj, f, indent=None, separators=(",", ":"), sort_keys=True)


def normalise(obj: Any) -> Any:
    """The JSON image of ``obj`` (tuples -> lists, keys -> str), so stored and new configs compare."""
    return json.loads(json.dumps(obj, sort_keys=True))


class Difference(NamedTuple):
    """Where a folder's config and a run's differ: the dotted ``path`` ("methods.psmc.num_particles") and the
    line that says how ("methods.psmc.num_particles: 64 in the folder != 16 now")."""

    path: str
    text: str


def config_mismatch(out_dir: str, diffs: Sequence[Difference]) -> ConfigMismatchError:
    """The refusal of a --resume whose config differs from the folder's at ``diffs`` (``config_differences``); where
    only fingerprints differ (of trained weights, of the world built, of a policy's training data), the same options
    cannot help: it says why."""
    advice = "use another --out or the same options"
    if all(d.path.rpartition(".")[2] in ("fingerprint", "data_hash") for d in diffs):
        caches = [option for option, path in (("--policy-cache", "policy."), ("--learned-cache", "world.learned_model."))
                  if any(d.path.startswith(path) for d in diffs)]
        advice = ("the same options built other bits: weights trained on another CPU or core count (XLA rounds "
                  "differently) or other code; resume with the code" + "".join(f" and the {c}" for c in caches)
                  + " that made the folder, or use another --out")
    return ConfigMismatchError(f"--resume: the run in {out_dir!r} was made with a different config, refusing to mix "
                               f"results; {advice}. Differences:\n  " + "\n  ".join(d.text for d in diffs))


def config_differences(stored: Any, new: Any, prefix: str = "") -> list[Difference]:
    """Where two JSON configs differ, path by path (e.g. "methods.psmc.num_particles: 64 in the folder != 16 now")."""
    if isinstance(stored, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(stored) | set(new)):
            path = f"{prefix}.{key}" if prefix else str(key)
            if key not in stored:
                out.append(Difference(path, f"{path}: absent in the folder, {new[key]!r} now"))
            elif key not in new:
                out.append(Difference(path, f"{path}: {stored[key]!r} in the folder, absent now"))
            else:
                out += config_differences(stored[key], new[key], path)
        return out
    return [] if stored == new else [Difference(prefix, f"{prefix}: {stored!r} in the folder != {new!r} now")]


def _without(config: Any, keys: Sequence[str]) -> Any:
    return {k: v for k, v in config.items() if k not in keys} if isinstance(config, dict) else config


def _check_name(kind: str, name: str) -> str:
    if not isinstance(name, str) or not _SAFE_NAME.match(name):
        raise ValueError(f"{kind} name {name!r} must match {_SAFE_NAME.pattern} (it becomes a folder name)")
    return name


class RunStore:
    """A run folder: config check, lock, atomic per-episode records. Use ``RunStore.open``."""

    def __init__(self, out_dir: str, config: dict):
        self.out_dir = out_dir
        self.config = config
        self._lock_fd: int | None = None

    # -- opening -----------------------------------------------------------------------------
    @classmethod
    def open(cls, out_dir: str, config: dict, resume: bool) -> "RunStore":
        """Opens ``out_dir`` for writing ``config``'s episodes.

        Without ``resume`` the folder must not hold a run yet (so nothing is overwritten); with it,
        the folder's config.json must equal ``config`` (ConfigMismatchError lists the differences),
        except that ``config["methods"]`` (name -> parameters) is compared by name: a method in both
        must have the same parameters, a method new to the folder is added to its config.json.
        A folder without config.json is started fresh either way.
        """
        config = cls._config_to_write(out_dir, config, resume)
        store = cls(out_dir, config)
        store._acquire_lock()
        store._remove_temporaries()
        write_json_atomic(os.path.join(out_dir, CONFIG_NAME), config)
        return store

    @classmethod
    def check_open(cls, out_dir: str, config: dict, resume: bool, later: Sequence[str] = ()) -> dict:
        """The checks of ``open`` (the same errors), reading only, with the top-level keys in ``later`` left
        out: what a run can check before it loads (or trains) the policy and builds the world that
        ``later`` ("policy", "world") describe. Returns the config ``open`` would write (the folder's, with
        ``config``'s new methods; ``config`` itself for a new folder)."""
        return cls._config_to_write(out_dir, config, resume, later=tuple(later))

    @classmethod
    def _config_to_write(cls, out_dir: str, config: dict, resume: bool, later: tuple = ()) -> dict:
        """``config`` merged with the folder's (``open``'s rules), or RunFolderError / ConfigMismatchError."""
        config = normalise(config)
        path = os.path.join(out_dir, CONFIG_NAME)
        if not os.path.exists(path):
            return config
        if not resume:
            raise RunFolderError(f"--out {out_dir!r} already holds a run ({path}); pass --resume to continue it, "
                                 "or choose another --out")
        stored = cls.open_readonly(out_dir).config
        diffs = config_differences(_without(stored, ("methods", *later)), _without(config, ("methods", *later)))
        shared = set(stored.get("methods", {})) & set(config.get("methods", {}))
        diffs += config_differences({m: stored["methods"][m] for m in shared},
                                    {m: config["methods"][m] for m in shared}, "methods")
        if diffs:
            raise config_mismatch(out_dir, diffs)
        # methods new to this folder are added to its config (their episodes do not exist yet)
        return {**stored, "methods": {**stored.get("methods", {}), **config.get("methods", {})}}

    @classmethod
    def open_readonly(cls, out_dir: str, run: str | None = None) -> "RunStore":
        """Opens an existing run folder for reading (no lock, nothing written but the report). With ``run``
        (``--report-only``, which rewrites the folder's report), a folder of another run is refused."""
        path = os.path.join(out_dir, CONFIG_NAME)
        try:
            with open(path) as f:
                config = json.load(f)
        except FileNotFoundError:
            raise RunFolderError(f"--out {out_dir!r} holds no run (no {CONFIG_NAME})") from None
        except (OSError, json.JSONDecodeError) as err:
            raise RunFolderError(f"cannot read {path}: {err}") from None
        if run is not None and config.get("run") != run:
            raise RunFolderError(f"--out {out_dir!r} holds a {config.get('run')!r} run, not a {run!r} one; rebuild its "
                                 f"report with `python -m bench {config.get('run')} --out {out_dir} --report-only`")
        return cls(out_dir, config)

    def _acquire_lock(self) -> None:
        """Takes DIR/.lock with ``flock``: the kernel releases it when its process ends, however it ends (a
        killed run's lock file is taken over, whatever its pid, host or container), and it holds on a shared
        file system that supports locks (NFSv4). The file names the writer for the refusal's message."""
        os.makedirs(self.out_dir, exist_ok=True)
        lock = os.path.join(self.out_dir, LOCK_NAME)
        for _ in range(8):
            fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = "unnamed"
                with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
                    named = json.loads(os.pread(fd, 4096, 0))
                    holder = f"pid {named['pid']} on host {named['host']!r}"
                os.close(fd)
                raise RunFolderError(f"--out {self.out_dir!r} is being written by another process ({holder}, which "
                                     f"holds {lock}); wait for that run") from None
            except OSError as err:  # a file system without locks
                os.close(fd)
                raise RunFolderError(f"--out {self.out_dir!r}: cannot lock {lock} ({err})") from None
            with contextlib.suppress(FileNotFoundError):
                if os.stat(lock).st_ino == os.fstat(fd).st_ino:  # not a file its last holder removed meanwhile
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode(), 0)
                    self._lock_fd = fd
                    return
            os.close(fd)
        raise RunFolderError(f"could not take the lock {lock}")

    def _remove_temporaries(self) -> None:
        """Deletes the temporary files of a killed writer (their episodes did not finish)."""
        for root, _, names in os.walk(os.path.join(self.out_dir, "episodes")):
            for name in names:
                if name.startswith(".") and ".tmp" in name:
                    os.remove(os.path.join(root, name))

    def close(self) -> None:
        if self._lock_fd is not None:  # removed while held: an opener of the old file sees it gone and retries
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(self.out_dir, LOCK_NAME))
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- episodes ------------------------------------------------------------------------------
    def episode_path(self, setting: str, method: str, episode: int) -> str:
        _check_name("setting", setting)
        _check_name("method", method)
        return os.path.join(self.out_dir, "episodes", setting, method, f"{int(episode):05d}.json")

    def write(self, record: dict) -> str:
        """Atomically writes one finished episode; refuses to overwrite a finished one."""
        path = self.episode_path(record["setting"], record["method"], record["episode"])
        if os.path.exists(path):
            raise RunFolderError(f"episode already on disk, refusing to repeat it: {path}")
        write_json_atomic(path, normalise(record))
        return path

    def finished(self, setting: str, method: str) -> set[int]:
        """Episode indices on disk for a cell (temporary files of unfinished writes are not counted)."""
        folder = os.path.dirname(self.episode_path(setting, method, 0))
        if not os.path.isdir(folder):
            return set()
        return {int(name[:-5]) for name in os.listdir(folder) if re.fullmatch(r"\d+\.json", name)}

    def load(self, setting: str, method: str, episodes: Iterable[int] | None = None) -> list[dict]:
        """The records of a cell (all on disk, or those of ``episodes``), ordered by episode."""
        wanted = sorted(self.finished(setting, method) if episodes is None
                        else set(episodes) & self.finished(setting, method))
        out = []
        for i in wanted:
            path = self.episode_path(setting, method, i)
            try:
                with open(path) as f:
                    out.append(json.load(f))
            except json.JSONDecodeError:
                os.replace(path, path + ".corrupt")  # never counted; resume will run it again
        return out

    def log_session(self, entry: dict) -> None:
        """Appends one JSON line describing this process (host, machine, pid, warm-up seconds, ...)."""
        with open(os.path.join(self.out_dir, "sessions.jsonl"), "a") as f:
            f.write(json.dumps(normalise(entry), sort_keys=True) + "\n")

    def sessions(self) -> list[dict]:
        """The lines of sessions.jsonl, oldest first ([] without the file; a line cut short by a kill is skipped)."""
        path = os.path.join(self.out_dir, "sessions.jsonl")
        if not os.path.isfile(path):
            return []
        out = []
        with open(path) as f:
            for line in f:
                with contextlib.suppress(json.JSONDecodeError):
                    out.append(json.loads(line))
        return out
