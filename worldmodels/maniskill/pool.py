"""Executors that step a batch of particles on ManiSkill's CPU backend (physx_cpu, num_envs=1).

* :class:`LocalExecutor`: one env in this process; particles stepped one after another.
* :class:`WorkerPool`: W worker processes (multiprocessing, ``spawn``), each with its own env. A batch
  of N particles is cut into contiguous slices (up to 4 per worker) that idle workers take in turn,
  and the answers are concatenated back in order, so results are identical to :class:`LocalExecutor`
  (restores are bit-exact on CPU, whichever env steps a particle).

Fault handling in the pool: a worker that dies (EOF on its pipe, process gone) or does not answer
within ``step_timeout`` seconds (hung) is killed, restarted with a fresh env, and its slice is sent
again; every restart is logged with ``warnings.warn``. A slice that fails ``max_retries + 1`` times
raises :class:`WorkerPoolError` naming the worker, the slice and the last failure. A Python exception
raised inside a worker (a deterministic error, e.g. bad input) is not retried: it is re-raised at once
as :class:`WorkerPoolError` with the worker's traceback. No particle is ever silently dropped: a call
either returns all N results or raises.

All executors share one interface: ``layout``, ``step(batch, actions)``, ``refresh(batch)``,
``reset(seed)``, ``close()`` over the boundary records of :mod:`worldmodels.maniskill.env`.
"""
from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import time
import traceback
import warnings

import numpy as np

from worldmodels.maniskill.env import (EnvSpec, SimEnv, concat_records, refresh_records, reset_records, row_slices,
                                       slice_edit, slice_rows, step_records)


class WorkerPoolError(RuntimeError):
    """A worker failed repeatedly (crash/hang) or raised an exception; carries the details."""


class LocalExecutor:
    """One physx_cpu env in the calling process (the single-process reference)."""

    def __init__(self, spec: EnvSpec, seed: int = 0):
        self.spec = spec
        self.sim = SimEnv(spec, num_envs=1, seed=seed)
        self.layout = self.sim.layout
        self.num_workers = 1

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        return step_records(self.sim, batch, actions, edit)

    def refresh(self, batch: dict) -> dict:
        return refresh_records(self.sim, batch)

    def reset(self, seed: int) -> dict:
        return self.sim.reset(seed)

    def reset_many(self, seeds) -> dict:
        return reset_records(self.sim, [int(x) for x in np.asarray(seeds).reshape(-1)])

    def close(self) -> None:
        self.sim.close()


def _worker_main(conn, spec: EnvSpec, seed: int, hook_modules: tuple) -> None:
    """Worker process: build one env, then serve (op, seq, payload) requests until 'close'."""
    try:
        import importlib

        import torch

        torch.set_num_threads(1)  # one core per worker; the pool is the parallelism
        for name in hook_modules:
            importlib.import_module(name)
        sim = SimEnv(spec, num_envs=1, seed=seed)
        conn.send(("ready", os.getpid(), sim.layout))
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
            if op == "step":
                out = step_records(sim, *payload)
            elif op == "refresh":
                out = refresh_records(sim, payload)
            elif op == "reset":
                out = sim.reset(payload)
            elif op == "reset_many":
                out = reset_records(sim, payload)
            else:
                raise ValueError(f"unknown worker op {op!r}")
            conn.send(("ok", seq, out))
        except Exception:
            conn.send(("error", seq, traceback.format_exc()))


class _Worker:
    def __init__(self, proc, conn, pid):
        self.proc, self.conn, self.pid = proc, conn, pid


class WorkerPool:
    """W spawned worker processes, one physx_cpu env each (see module doc for fault handling).

    Args:
      spec: the env every worker builds.
      num_workers: W >= 1 (default: the number of CPU cores this process may use).
      step_timeout: seconds a worker may take for one slice before it counts as hung.
      start_timeout: seconds a worker may take to import ManiSkill and build its env.
      max_retries: restarts per slice before :class:`WorkerPoolError`.
      hook_modules: modules each worker imports first (e.g. ones that register TaskHooks).
      slices_per_worker: a batch is cut into up to W * slices_per_worker contiguous slices that idle
        workers take in turn (dynamic load balancing on shared cores); 1 = one static slice each.
    """

    def __init__(self, spec: EnvSpec, num_workers: int | None = None, step_timeout: float = 120.0,
                 start_timeout: float = 300.0, max_retries: int = 2, hook_modules: tuple = (),
                 slices_per_worker: int = 4):
        if num_workers is None:
            num_workers = max(1, len(os.sched_getaffinity(0)))
        if int(num_workers) < 1:
            raise ValueError(f"num_workers must be >= 1, got {num_workers}")
        if not step_timeout > 0:
            raise ValueError(f"step_timeout must be > 0, got {step_timeout}")
        if int(max_retries) < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.spec = spec
        self.num_workers = int(num_workers)
        self.step_timeout = float(step_timeout)
        self.start_timeout = float(start_timeout)
        self.max_retries = int(max_retries)
        self.hook_modules = tuple(hook_modules)
        if int(slices_per_worker) < 1:
            raise ValueError(f"slices_per_worker must be >= 1, got {slices_per_worker}")
        self.slices_per_worker = int(slices_per_worker)
        self.restarts = 0
        self._seq = 0
        self._ctx = mp.get_context("spawn")
        self.layout = None
        self._workers: list[_Worker | None] = [None] * self.num_workers
        procs = [self._launch(i) for i in range(self.num_workers)]  # start all, then wait for all
        for i, (proc, conn) in enumerate(procs):
            self._workers[i] = self._await_ready(i, proc, conn)

    # ---- process management ----------------------------------------------------------------
    def _launch(self, i: int):
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, self.spec, i, self.hook_modules),
                                 daemon=True, name=f"maniskill-worker-{i}")
        proc.start()
        child.close()
        return proc, parent

    def _await_ready(self, i: int, proc, conn) -> _Worker:
        if not conn.poll(self.start_timeout):
            proc.kill()
            raise WorkerPoolError(f"worker {i} did not start within start_timeout={self.start_timeout}s")
        try:
            msg = conn.recv()
        except EOFError:
            raise WorkerPoolError(f"worker {i} died while starting (exit code {proc.exitcode})") from None
        if msg[0] != "ready":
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
        warnings.warn(f"ManiSkill worker {i} {why}; restarting it (restart #{self.restarts})",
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

    def step(self, batch: dict, actions: np.ndarray, edit: dict | None = None) -> dict:
        """Step N particles split over the workers; results in particle order."""
        slices = self._split(actions.shape[0])
        return concat_records(self._run("step", [(slice_rows(batch, s), actions[s], slice_edit(edit, s))
                                                 for s in slices]))

    def refresh(self, batch: dict) -> dict:
        return concat_records(self._run("refresh", [slice_rows(batch, s)
                                                    for s in self._split(batch["physics"].shape[0])]))

    def reset(self, seed: int) -> dict:
        return self._run("reset", [int(seed)])[0]

    def reset_many(self, seeds) -> dict:
        """Boundary records of ManiSkill's episode randomisation for each seed, split over the workers."""
        seeds = [int(x) for x in np.asarray(seeds).reshape(-1)]
        return concat_records(self._run("reset_many", [seeds[s] for s in self._split(len(seeds))]))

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

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
