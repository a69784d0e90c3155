"""Host executors shared by the simulator bridges (ManiSkill, Meta-World): where a batch of particles
is simulated. One interface, three places:

* :class:`LocalExecutor`: one simulator in this process; particles stepped one after another.
* :class:`WorkerPool`: W worker processes (multiprocessing, ``spawn``), one simulator each. A batch of
  N particles is cut into contiguous slices (up to ``slices_per_worker`` per worker) that idle
  workers take in turn, and the answers are concatenated back in row order, so results equal the
  local executor's wherever a restore is exact.
* :class:`RayActorExecutor`: one simulator per Ray actor (local cluster or ``address``), the same
  slicing through ``ray.util.ActorPool``.

Every executor has ``layout``, ``num_workers``, ``step(batch, actions, edit=None)``,
``refresh(batch)``, ``reset(seed)``, ``reset_many(seeds)``, ``close()`` (:class:`SimulatorExecutor`). A *batch* is a dict of numpy
arrays with a leading particle axis (a bridge's boundary record); ``actions`` float32[n, K, A];
``edit`` an optional dict of per-row arrays (``at``, ``values``) plus static entries, sliced with
the rows. What is simulated comes from a *factory*: a picklable object with

    name: str                   shown in messages ("ManiSkill", "Meta-World")
    setup_worker() -> None      run first in each worker process / actor (threads, imports)
    build(seed: int) -> sim     the simulator ops: ``layout``, ``step(batch, actions, edit)``,
                                ``refresh(batch)``, ``reset(seed)``, ``reset_many(seeds)``, ``close()``

A bridge's JAX world reaches its executor from host callbacks through an integer handle
(``register_executor`` / ``registered`` / ``release_executor``; the world class mixes in
:class:`OnRegisteredExecutor`), and a callback flattens its vmapped inputs with ``flatten_batch``.

Start-up of the pool: a worker must come up within ``alive_timeout`` and build its simulator within
``start_timeout``; past either, or when one dies while starting, every worker is stopped and
:class:`WorkerPoolError` names the worker and the phase. Fault handling in the pool: a worker that dies
(EOF on its pipe, process gone) or does not answer within ``step_timeout`` seconds (hung) is killed,
restarted with a fresh simulator, and its slice is sent again; every restart is logged with
``warnings.warn``. A slice that fails ``max_retries + 1`` times raises :class:`WorkerPoolError` naming
the worker, the slice and the last failure. A Python exception raised inside a worker (a deterministic
error, e.g. bad input) is not retried: it is re-raised at once as :class:`WorkerPoolError` with the
worker's traceback. No particle is ever silently dropped: a call either returns all N results or raises.
Ray actors: an actor whose process dies is restarted by Ray (``max_restarts``) and its slice re-sent
(``max_task_retries``); every call is a pure function of its inputs (the state is restored from the
batch), so a retried slice gives the same answer; an actor that does not answer within ``step_timeout``
(hung) fails the call with :class:`WorkerPoolError`, and every actor is replaced by a new one.
"""
from __future__ import annotations

import contextlib
import itertools
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import socket
import time
import traceback
import warnings
from typing import Any, Protocol

import numpy as np

from worldmodels.ray_cluster import check_cluster_holds, ensure_ray


class SimulatorExecutor(Protocol):
    """The one interface of LocalExecutor, WorkerPool and RayActorExecutor (and the ManiSkill GPU
    executor): where one batch of particles is simulated (see the module docstring for the shapes)."""

    layout: Any
    num_workers: int

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict: ...

    def refresh(self, batch: dict) -> dict: ...

    def reset(self, seed: int, *extra) -> dict: ...

    def reset_many(self, seeds, *extra) -> dict: ...

    def close(self) -> None: ...


# ---- handles: executors reachable from traced code -----------------------------------------------

_REGISTERED: dict[int, Any] = {}
_NEXT_HANDLE = itertools.count(1)


def register_executor(executor) -> int:
    """Make a host executor reachable from traced code (a bridge world's host callbacks); returns its
    handle, an int the world keeps as static pytree metadata."""
    handle = next(_NEXT_HANDLE)
    _REGISTERED[handle] = executor
    return handle


def registered(handle: int):
    """The executor behind ``handle``."""
    return _REGISTERED[handle]


def release_executor(handle: int) -> None:
    """Close and forget an executor (its worlds stop working)."""
    ex = _REGISTERED.pop(handle, None)
    if ex is not None:
        ex.close()


class OnRegisteredExecutor:
    """What a bridge world (ManiSkill, Meta-World) with a ``handle`` field gets: its ``executor`` and a
    ``close`` that releases it (and every world sharing the handle)."""

    @property
    def executor(self):
        return registered(self.handle)

    def close(self) -> None:
        """Close the executor behind this world (and every world sharing its handle)."""
        release_executor(self.handle)


def flatten_batch(arrays, core_ranks):
    """A host callback's inputs: the leading (vmapped) axes of all arrays broadcast to one batch shape
    and flattened to n rows. Returns (batch shape, [array[n, *core]])."""
    lead = [a.shape[: a.ndim - r] for a, r in zip(arrays, core_ranks)]
    bshape = np.broadcast_shapes(*lead)
    n = int(np.prod(bshape, dtype=np.int64))
    flat = []
    for a, r in zip(arrays, core_ranks):
        a = np.asarray(a)
        core = a.shape[a.ndim - r:]
        flat.append(np.broadcast_to(a, bshape + core).reshape((n,) + core))
    return bshape, flat


class WorkerPoolError(RuntimeError):
    """A worker failed repeatedly (crash/hang) or raised an exception; carries the details."""


# ---- batches -------------------------------------------------------------------------------------

def row_slices(n: int, pieces: int) -> list[slice]:
    """Up to ``pieces`` contiguous, non-empty, nearly equal slices of ``range(n)`` (how the executors
    cut a batch of particles over their workers)."""
    pieces = min(max(n, 1), pieces)
    bounds = np.linspace(0, n, pieces + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def slice_rows(batch: dict, rows: slice) -> dict:
    """The rows of every array of a boundary record."""
    return {k: v[rows] for k, v in batch.items()}


def concat_records(outs: list) -> dict:
    """The records of consecutive slices joined back in row order."""
    return {k: np.concatenate([o[k] for o in outs], axis=0) for k in outs[0]}


def slice_edit(edit: dict | None, rows: slice) -> dict | None:
    """The rows of an ``edit`` (its ``at`` and ``values``; other entries are static)."""
    if edit is None:
        return None
    return dict(edit, at=np.asarray(edit["at"])[rows], values=np.asarray(edit["values"])[rows])


def batch_rows(batch: dict) -> int:
    """n, the particle count of a boundary record."""
    return int(next(iter(batch.values())).shape[0])


class _Sharded:
    """The batch ops of every executor over ``_run(op, payloads)`` and ``_split(n)``."""

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        """Step N particles split over the workers; results in particle order."""
        slices = self._split(actions.shape[0])
        return concat_records(self._run("step", [(slice_rows(batch, s), actions[s], slice_edit(edit, s))
                                                 for s in slices]))

    def refresh(self, batch: dict) -> dict:
        return concat_records(self._run("refresh", [(slice_rows(batch, s),) for s in self._split(batch_rows(batch))]))

    def reset(self, seed: int, *extra) -> dict:
        return self._run("reset", [(int(seed),) + extra])[0]

    def reset_many(self, seeds, *extra) -> dict:
        """Boundary records of the simulator's episode randomisation for each seed, split over the
        workers; ``extra`` (e.g. Meta-World's setting name) goes to every slice."""
        seeds = [int(x) for x in np.asarray(seeds).reshape(-1)]
        return concat_records(self._run("reset_many", [(seeds[s],) + extra for s in self._split(len(seeds))]))

    def call(self, op: str, batch: dict, *extra) -> dict:
        """A simulator-specific batch op (one of the sim's ``extra_ops``, e.g. Meta-World's
        ``expert_plan``), rows split over the workers like ``step``; ``extra`` goes to every slice."""
        return concat_records(self._run(op, [(slice_rows(batch, s),) + extra for s in self._split(batch_rows(batch))]))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _OnOneSimulator:
    """The executor interface over one simulator in this process, ``self.ops`` (LocalExecutor, SimActor)."""

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        return self.ops.step(batch, actions, edit)

    def refresh(self, batch: dict) -> dict:
        return self.ops.refresh(batch)

    def reset(self, seed: int, *extra) -> dict:
        return self.ops.reset(seed, *extra)

    def reset_many(self, seeds, *extra) -> dict:
        return self.ops.reset_many([int(x) for x in np.asarray(seeds).reshape(-1)], *extra)

    def call(self, op: str, batch: dict, *extra) -> dict:
        if op not in getattr(self.ops, "extra_ops", ()):
            raise ValueError(f"op: unknown simulator op {op!r}")
        return getattr(self.ops, op)(batch, *extra)


class LocalExecutor(_OnOneSimulator, _Sharded):
    """One simulator in the calling process (the single-process reference)."""

    def __init__(self, factory, seed: int = 0):
        self.factory = factory
        self.ops = factory.build(seed)
        self.layout = self.ops.layout
        self.num_workers = 1

    def close(self) -> None:
        self.ops.close()


def check_build_seed(seed: Any) -> None:
    """ValueError naming ``seed`` unless it is an int in [0, 2**32 - 1]: the seed a simulator is built with
    (``factory.build(seed)``), checked by the worlds' ``make_world`` before anything is built."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= 2**32 - 1:
        raise ValueError(f"seed: expected an int in [0, 2**32 - 1], got {seed!r}")


def check_pool_kwargs(kwargs: dict, backend: str) -> None:
    """TypeError naming them when keyword arguments of the pool and Ray executors (``slices_per_worker``,
    ``address``, ...) come with another ``backend``: they would be dropped without a word (a typo included).
    Checked by the worlds' ``make_world`` before anything is built."""
    if kwargs and backend not in ("pool", "ray"):
        raise TypeError(f"make_world() got {', '.join(map(repr, sorted(kwargs)))}: keyword arguments of the "
                        f"'pool' and 'ray' backends, not of backend {backend!r}")


def _check_timeouts(**timeouts: float) -> None:
    """ValueError naming the first of the executor's timeouts (seconds) that is not > 0."""
    for name, value in timeouts.items():
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")


# ---- worker processes ------------------------------------------------------------------------------

def _worker_main(conn, factory, seed: int) -> None:
    """Worker process: say it is up, build one simulator, then serve (op, seq, payload) requests until 'close'."""
    conn.send(("alive", os.getpid(), None))  # the interpreter runs: from here on, start_timeout
    try:
        factory.setup_worker()
        ops = factory.build(seed)
        conn.send(("ready", os.getpid(), ops.layout))
    except Exception:  # report start-up failures instead of dying silently
        conn.send(("error", -1, traceback.format_exc()))
        return
    while True:
        try:
            op, seq, payload = conn.recv()
        except (EOFError, OSError):
            return
        if op == "close":
            return
        try:
            if op not in ("step", "refresh", "reset", "reset_many") + tuple(getattr(ops, "extra_ops", ())):
                raise ValueError(f"unknown worker op {op!r}")
            conn.send(("ok", seq, getattr(ops, op)(*payload)))
        except Exception:
            conn.send(("error", seq, traceback.format_exc()))


class _Worker:
    def __init__(self, proc, conn, pid):
        self.proc, self.conn, self.pid = proc, conn, pid


class WorkerPool(_Sharded):
    """W spawned worker processes, one simulator each (see the module doc for fault handling).

    Args:
      factory: what every worker builds (module doc).
      num_workers: W >= 1 (default: the number of CPU cores this process may use).
      step_timeout: seconds a worker may take for one slice before it counts as hung.
      alive_timeout: seconds a spawned worker may take to run at all (its interpreter, the main
        module's import, unpickling the factory); a worker that never comes up fails after these.
      start_timeout: seconds a worker may take, once up, to import its simulator and build it.
      max_retries: restarts per slice before :class:`WorkerPoolError`.
      slices_per_worker: a batch is cut into up to W * slices_per_worker contiguous slices that idle
        workers take in turn (dynamic load balancing on shared cores); 1 = one static slice each.
    """

    def __init__(self, factory, num_workers: int | None = None, step_timeout: float = 120.0,
                 start_timeout: float = 300.0, max_retries: int = 2, slices_per_worker: int = 4,
                 alive_timeout: float = 30.0):
        if num_workers is None:
            num_workers = max(1, len(os.sched_getaffinity(0)))
        if int(num_workers) < 1:
            raise ValueError(f"num_workers must be >= 1, got {num_workers}")
        _check_timeouts(step_timeout=step_timeout, start_timeout=start_timeout, alive_timeout=alive_timeout)
        if int(max_retries) < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        if int(slices_per_worker) < 1:
            raise ValueError(f"slices_per_worker must be >= 1, got {slices_per_worker}")
        self.factory = factory
        self.num_workers = int(num_workers)
        self.step_timeout = float(step_timeout)
        self.start_timeout = float(start_timeout)
        self.alive_timeout = float(alive_timeout)
        self.max_retries = int(max_retries)
        self.slices_per_worker = int(slices_per_worker)
        self.restarts = 0
        self._seq = 0
        self._ctx = mp.get_context("spawn")
        self.layout = None
        self._workers: list[_Worker | None] = [None] * self.num_workers
        procs = [self._launch(i) for i in range(self.num_workers)]  # start all, then wait for all
        try:
            for i, (proc, conn) in enumerate(procs):
                self._workers[i] = self._await_ready(i, proc, conn)
        except BaseException:  # one worker failed to start: stop the others too
            for proc, conn in procs:
                proc.kill()
                conn.close()
            raise

    # ---- process management ----------------------------------------------------------------
    def _launch(self, i: int):
        parent, child = self._ctx.Pipe(duplex=True)
        name = self.factory.name.lower().replace("-", "")
        proc = self._ctx.Process(target=_worker_main, args=(child, self.factory, i),
                                 daemon=True, name=f"{name}-worker-{i}")
        proc.start()
        child.close()
        return proc, parent

    def _await_ready(self, i: int, proc, conn) -> _Worker:
        """The started worker ``i``: it must come up within alive_timeout, then build its simulator
        within start_timeout; else it is killed and a WorkerPoolError names the phase."""
        phases = (("alive_timeout", self.alive_timeout, "come up (its interpreter, the main module's import, "
                   "unpickling the factory)", "a script that starts a pool must do so under "
                   "`if __name__ == '__main__':`"),
                  ("start_timeout", self.start_timeout, "build its simulator", "it crashed while building it"))
        for option, timeout, what, hint in phases:
            if not conn.poll(timeout):
                proc.kill()
                raise WorkerPoolError(f"worker {i} did not {what} within {option}={timeout}s")
            try:
                msg = conn.recv()
            except EOFError:
                proc.join(timeout=5)
                raise WorkerPoolError(f"worker {i} died while starting (exit code {proc.exitcode}; its traceback, "
                                      f"if any, is on stderr; {hint})") from None
            if msg[0] == "error":
                proc.kill()
                raise WorkerPoolError(f"worker {i} failed to build its env:\n{msg[2]}")
        if self.layout is None:
            self.layout = msg[2]
        return _Worker(proc, conn, msg[1])

    def _kill(self, i: int) -> None:
        w = self._workers[i]
        if w is None:
            return
        try:
            w.proc.kill()
            w.proc.join(timeout=10)
        finally:
            w.conn.close()
            self._workers[i] = None

    def _restart(self, i: int, why: str) -> None:
        self._kill(i)
        self.restarts += 1
        warnings.warn(f"{self.factory.name} worker {i} {why}; restarting it (restart #{self.restarts})",
                      RuntimeWarning, stacklevel=3)
        self._workers[i] = self._await_ready(i, *self._launch(i))

    @property
    def pids(self) -> list[int]:
        """Process ids of the live workers (for monitoring and fault-injection tests)."""
        return [w.pid for w in self._workers if w is not None]

    # ---- requests ----------------------------------------------------------------------------
    def _send(self, i: int, op: str, payload) -> int:
        if self._workers[i] is None:  # killed after an earlier failed call: start it again
            self._workers[i] = self._await_ready(i, *self._launch(i))
        self._seq += 1
        self._workers[i].conn.send((op, self._seq, payload))
        return self._seq

    def _run(self, op: str, payloads: list) -> list:
        """Run every payload (a slice of the batch) on some worker; answers in payload order.

        Dynamic scheduling: an idle worker takes the next queued slice, so a worker that gets less
        CPU (other processes on its core) simply does fewer slices. A failed slice (crash, hang) goes
        back to the front of the queue after its worker is restarted; after ``max_retries`` failures
        of one slice the call raises.
        """
        attempts = [0] * len(payloads)
        results: list = [None] * len(payloads)
        queue = list(range(len(payloads)))
        busy: dict[int, tuple[int, int, float]] = {}  # worker -> (task, seq, sent at)
        done = 0
        while done < len(payloads):
            for i in range(self.num_workers):  # hand out work to idle workers
                if queue and i not in busy:
                    task = queue.pop(0)
                    try:
                        busy[i] = (task, self._send(i, op, payloads[task]), time.monotonic())
                    except (BrokenPipeError, OSError) as e:
                        self._fail(i, task, attempts, queue, op, len(payloads),
                                   f"crashed (its pipe is closed: {type(e).__name__}) before {op!r}")
            ready = mp_connection.wait([self._workers[i].conn for i in busy], timeout=0.05)
            for i in list(busy):
                task, seq, t0 = busy[i]
                w = self._workers[i]
                failure = None
                try:
                    if w.conn in ready or w.conn.poll(0):
                        status, rseq, out = w.conn.recv()
                        if rseq != seq:
                            continue  # a stale answer; keep waiting for ours
                        if status == "error":
                            del busy[i]
                            raise WorkerPoolError(f"worker {i} raised during {op!r} on slice {task}:\n{out}")
                        results[task] = out
                        done += 1
                        del busy[i]
                        continue
                    if not w.proc.is_alive():
                        failure = f"crashed (exit code {w.proc.exitcode}) during {op!r}"
                    elif time.monotonic() - t0 > self.step_timeout:
                        failure = f"hung: no answer to {op!r} within step_timeout={self.step_timeout}s"
                except (EOFError, OSError, BrokenPipeError) as e:
                    failure = f"crashed during {op!r} ({type(e).__name__})"
                if failure is not None:
                    del busy[i]
                    self._fail(i, task, attempts, queue, op, len(payloads), failure)
        return results

    def _fail(self, i: int, task: int, attempts: list, queue: list, op: str, num: int, failure: str) -> None:
        """Count a failure of ``task`` on worker ``i``: restart the worker and requeue, or give up."""
        attempts[task] += 1
        if attempts[task] > self.max_retries:
            self._kill(i)  # restarted lazily by the next call
            raise WorkerPoolError(
                f"worker {i} failed {attempts[task]} times on {op!r} (slice {task} of {num}); last "
                f"failure: {failure}. No result was dropped: the whole call failed.")
        self._restart(i, failure)
        queue.insert(0, task)

    def _split(self, n: int) -> list[slice]:
        """Contiguous slices: ``slices_per_worker`` per worker (fewer when n is small)."""
        return row_slices(n, self.num_workers * self.slices_per_worker)

    def close(self) -> None:
        for i, w in enumerate(self._workers):
            if w is None:
                continue
            try:
                w.conn.send(("close", 0, None))
                w.proc.join(timeout=10)
            except (BrokenPipeError, OSError):
                pass
            self._kill(i)


# ---- Ray actors ------------------------------------------------------------------------------------

class SimActor(_OnOneSimulator):
    """The body of one Ray actor: one simulator (``factory.build``) and the executor ops."""

    def __init__(self, factory, seed: int):
        factory.setup_worker()
        self.ops = factory.build(seed)

    def info(self) -> tuple:
        return socket.gethostname(), os.getpid(), self.ops.layout



class RayActorExecutor(_Sharded):
    """Simulators as Ray actors (see the module doc).

    Args:
      factory: what every actor builds.
      num_actors: A >= 1.
      address: a Ray cluster to join (None: the one this process has, else a new local one).
      max_retries: restarts of an actor (and re-sends of the slice it was running) before an error.
      slices_per_actor: a batch is cut into up to A * slices_per_actor contiguous slices.
      actor_options: extra ``ray.remote`` options for the actors (e.g. ``{"resources": {...}}`` to
        place them on simulator machines).
      actor_class: the actor body (default :class:`SimActor`).
      start_timeout: seconds the actors may take to start and build their simulators.
      step_timeout: seconds an actor may take for one slice before it counts as hung: every actor is
        then killed and replaced by a new one (a fresh simulator) and the call raises
        :class:`WorkerPoolError` (``ray.get`` would wait for ever).

    Actors the cluster cannot place would wait for resources without end (``ray.get`` never returns):
    when ``num_actors`` actors need more CPUs, GPUs or custom resources than the cluster has, this
    raises ``worldmodels.ray_cluster.ClusterTooSmallError`` at once, naming what is short; actors that
    do not start within ``start_timeout`` (a cluster busy with other work) raise :class:`WorkerPoolError`.
    Both release what was started.
    """

    def __init__(self, factory, num_actors: int = 1, *, address: str | None = None, max_retries: int = 2,
                 slices_per_actor: int = 1, actor_options: dict | None = None, actor_class=SimActor,
                 start_timeout: float = 300.0, step_timeout: float = 120.0):
        _check_timeouts(start_timeout=start_timeout, step_timeout=step_timeout)
        for name, value, low in (("num_actors", num_actors, 1), ("max_retries", max_retries, 0),
                                 ("slices_per_actor", slices_per_actor, 1)):
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        ray, self._started = ensure_ray(address)
        self._ray = ray
        self.factory = factory
        self.num_workers = int(num_actors)
        self.max_retries = int(max_retries)
        self.slices_per_actor = int(slices_per_actor)
        self.step_timeout = float(step_timeout)
        options = {"num_cpus": 1, "max_restarts": self.max_retries, "max_task_retries": self.max_retries,
                   **(actor_options or {})}
        self._actor_class = cls = ray.remote(**options)(actor_class)
        self._actors = []
        try:
            check_cluster_holds(ray, options, self.num_workers, f"{factory.name} actors")
            self._actors = [self._new_actor(cls, i) for i in range(self.num_workers)]
            refs = [a.info.remote() for a in self._actors]
            _, pending = ray.wait(refs, num_returns=len(refs), timeout=float(start_timeout))
            if pending:
                raise WorkerPoolError(f"{len(pending)} of {self.num_workers} {factory.name} Ray actors did not "
                                      f"start within start_timeout={float(start_timeout)}s")
            infos = self._get(refs, "start")
        except BaseException:
            self.close()  # the actors started so far, and the cluster if this call started it
            raise
        self.layout = infos[0][2]

    def _new_actor(self, cls, i: int):
        return cls.remote(self.factory, i)

    @property
    def pids(self) -> list[int]:
        """Process ids of the actors now (a restarted actor has a new one)."""
        return [p for _, p, _ in self._get([a.info.remote() for a in self._actors], "info")]

    def _get(self, refs, op: str):
        return self._guarded(op, lambda: self._ray.get(refs, timeout=self.step_timeout))

    def _guarded(self, op: str, fn):
        ray = self._ray
        try:
            return fn()
        except ray.exceptions.RayTaskError as err:  # the actor's own code raised: not retried
            raise WorkerPoolError(f"a {self.factory.name} Ray actor raised during {op!r}:\n{err}") from None
        except ray.exceptions.RayActorError as err:
            raise WorkerPoolError(f"a {self.factory.name} Ray actor died during {op!r} more than max_retries="
                                  f"{self.max_retries} times: {err}. No result was dropped: the whole call "
                                  "failed.") from None
        except TimeoutError:  # ray.get's GetTimeoutError, ActorPool.get_next's TimeoutError: an actor hung
            for i, actor in enumerate(self._actors):  # replaced, whatever their restart budget has left
                with contextlib.suppress(Exception):  # already gone
                    ray.kill(actor, no_restart=True)
                self._actors[i] = self._new_actor(self._actor_class, i)
            raise WorkerPoolError(f"no answer from the {self.factory.name} Ray actors to {op!r} within "
                                  f"step_timeout={self.step_timeout}s (hung); every actor was replaced by a new one. "
                                  "No result was dropped: the whole call failed.") from None

    def _run(self, op: str, payloads: list) -> list:
        """Every payload (a slice) on some actor; answers in payload order (dynamic: idle actors take
        the next slice)."""
        from ray.util import ActorPool

        if len(payloads) <= len(self._actors):  # one slice each
            return self._get([getattr(a, op).remote(*p) for a, p in zip(self._actors, payloads)], op)
        pool = ActorPool(self._actors)
        for p in payloads:
            pool.submit(lambda a, p: getattr(a, op).remote(*p), p)
        return self._guarded(op, lambda: [pool.get_next(timeout=self.step_timeout) for _ in payloads])

    def _split(self, n: int) -> list[slice]:
        return row_slices(n, self.num_workers * self.slices_per_actor)

    def call(self, op: str, batch: dict, *extra) -> dict:
        return concat_records(self._run("call", [(op, slice_rows(batch, s)) + extra
                                                 for s in self._split(batch_rows(batch))]))

    def close(self) -> None:
        for a in self._actors:
            try:
                self._ray.kill(a, no_restart=True)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._actors = []
        if self._started:
            self._ray.shutdown()
            self._started = False
