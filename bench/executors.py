"""Where the episodes of a benchmark or sweep run: work units, a local executor and a Ray executor.

A **work unit** (:class:`WorkUnit`) is a setting and a list of (method, episode) pairs:

- ``"serial"``: run by the serial runner (``bench.episodes.run_setting``: warm-up, then episodes in
  index order, the methods of an episode interleaved), so the latency ratios inside a unit come from
  one process under one load. Every episode has its own wall clock (``wall_s``).
- ``"batch"``: one method, up to B episodes as one compiled program (``bench.batched.run_batch``, pure-JAX
  worlds). Such an episode has no wall clock of its own (``wall_s`` is null) and carries the batch's
  (``batch``: size, mode, wall seconds); throughput comes from these, latency from serial episodes.

The driver (:func:`run_units`) cuts the missing episodes into units, hands them to an executor and
writes every finished episode into the run folder (``bench.store.RunStore``) as it arrives, so
``--resume``, ``--stop-after`` and the report work unchanged, and a run may switch executors (and
serial / batched) between resumes: an episode's record does not depend on where it ran (common random
numbers; batched episodes equal serial ones, see ``bench.batched``).

With batching, episodes ``0 .. latency_episodes-1`` of every setting run in one serial unit (all
methods interleaved): the latency subset. The last batch of every (setting, method), when it has a
padding slot free, recomputes episode 0 of that subset there, and the driver compares it with the
serial record (``session["batch_checks"]``; a difference is warned about, never written).

Executors:

- :class:`LocalUnitExecutor`: units run here, one after another; each episode is yielded as it finishes.
- :class:`RayUnitExecutor`: each unit is a Ray task (``ray.init()`` starts a local cluster, or joins
  ``ray_address``); a unit's records come back when the unit is done, so a worker that dies loses only
  its unfinished unit, which Ray runs again (``max_retries``; system failures only). An exception raised
  by the unit's own code is not retried: the run stops with the worker's traceback (the finished units
  are on disk).
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import sys
import time
import warnings
from typing import Any, Callable, Iterator, Mapping, NamedTuple, Protocol, Sequence

from bench.batched import BATCH_MODES, run_batch
from bench.episodes import StopRun, environment_and_model, progress_bar, run_setting
from bench.methods import make_planner
from bench.runner import episode_keys, episode_shape
from policies.validate import check_fields
from worldmodels.ray_cluster import ClusterTooSmallError, check_cluster_holds, ensure_ray

EXECUTORS = ("local", "ray")
UNIT_KINDS = ("serial", "batch")


@dataclasses.dataclass(frozen=True)
class Execution:
    """How a run's episodes are executed (never part of a run's config: results do not depend on it).

    executor: "local" or "ray"; ray_address: an existing cluster to join (None or "local": start a local one,
    ``ray_num_cpus`` CPUs, default all); batch_episodes B: run episodes B at a time as one program
    (None: the serial runner); batch_mode: ``bench.batched.BATCH_MODES``; latency_episodes S: with
    batching, episodes 0..S-1 of each setting run serially for the latency columns; shard_episodes:
    episode indices per serial unit (None: a whole setting per unit, the serial runner's order);
    max_retries: Ray re-runs of a unit whose worker died.
    """

    executor: str = "local"
    ray_address: str | None = None
    batch_episodes: int | None = None
    batch_mode: str = "map"
    latency_episodes: int = 4
    shard_episodes: int | None = None
    max_retries: int = 3
    ray_num_cpus: int | None = None

    def __post_init__(self):
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.executor!r}")
        if self.batch_mode not in BATCH_MODES:
            raise ValueError(f"batch_mode must be one of {BATCH_MODES}, got {self.batch_mode!r}")
        check_fields(self, optional_positive_ints=("batch_episodes", "shard_episodes", "ray_num_cpus"),
                     nonnegative_ints=("latency_episodes", "max_retries"))
        for field in ("ray_address", "ray_num_cpus"):
            if getattr(self, field) is not None and self.executor != "ray":
                raise ValueError(f"{field} is only used with executor='ray'")
        if self.ray_num_cpus is not None and self.ray_address not in (None, "local"):
            raise ValueError(f"ray_num_cpus is only for a local cluster the run starts, not for the one it joins "
                             f"at ray_address={self.ray_address!r}")

    def describe(self) -> dict:
        return dataclasses.asdict(self)


class WorkUnit(NamedTuple):
    """One setting's (method, episode) pairs, run serially or as one batch (see the module doc).
    ``checks``: episodes of the latency subset a batch unit recomputes for comparison (not written)."""

    setting: str
    kind: str
    pairs: tuple
    checks: tuple = ()

    def describe(self) -> str:
        methods = sorted({m for m, _ in self.pairs})
        episodes = sorted({e for _, e in self.pairs})
        return f"{self.kind} unit {self.setting} / {','.join(methods)} / episodes {episodes[0]}..{episodes[-1]}"


def _chunks(items: Sequence, size: int | None) -> list[list]:
    items = list(items)
    if size is None:
        return [items] if items else []
    return [items[i: i + size] for i in range(0, len(items), size)]


def make_units(exp: Any, pending: Mapping[tuple[str, str], Sequence[int]], execution: Execution) -> list[WorkUnit]:
    """The work units of the pending episodes ((setting, method) -> episode indices), setting by setting.

    Serial runs: units of ``shard_episodes`` episode indices (all their pending methods). Batched runs:
    one serial unit for the latency subset (episodes < ``latency_episodes``), then batch units of up to
    B episodes per method; the last batch of a (setting, method), when it has a padding slot free,
    also recomputes episode 0 of the latency subset (``checks``).
    """
    units: list[WorkUnit] = []
    batch = execution.batch_episodes
    cut = execution.latency_episodes if batch is not None else exp.episodes
    for s in exp.settings:
        by_method = {m: sorted(pending.get((s, m), ())) for m in exp.methods}
        serial_eps = sorted({e for es in by_method.values() for e in es if e < cut})
        for shard in _chunks(serial_eps, execution.shard_episodes):
            pairs = tuple((m, e) for e in shard for m in exp.methods if e in by_method[m])
            units.append(WorkUnit(s, "serial", pairs))
        if batch is None:
            continue
        for m in exp.methods:
            chunks = _chunks([e for e in by_method[m] if e >= cut], batch)
            for i, chunk in enumerate(chunks):
                room = i == len(chunks) - 1 and cut > 0 and len(chunk) < batch  # a padding slot is free
                units.append(WorkUnit(s, "batch", tuple((m, e) for e in chunk), (0,) if room else ()))
    return units


# -- running one unit (here or in a worker) -------------------------------------------------------

def unit_records(exp: Any, unit: WorkUnit, warmup_s: dict, status: Callable[[str | None], None] = lambda s: None
                 ) -> Iterator[dict]:
    """Yields the records of ``unit`` (without ``session``) as they finish; a batch unit yields its
    ``checks`` episodes too, marked ``"check": True`` (compared by the driver, never written)."""

    if unit.kind not in UNIT_KINDS:
        raise ValueError(f"unit kind must be one of {UNIT_KINDS}, got {unit.kind!r}")
    if unit.kind == "serial":
        todo = {m: [e for mm, e in unit.pairs if mm == m] for m in exp.methods}
        planners = {m: make_planner(exp.profile.method(m)) for m in exp.methods if todo[m]}
        yield from run_setting(exp, unit.setting, todo, planners, warmup_s, status)
        return

    (method,) = {m for m, _ in unit.pairs}
    episodes = [e for _, e in unit.pairs]
    spec = exp.profile.method(method)
    env, model_world = environment_and_model(exp, unit.setting)
    steps, _, chunks = episode_shape(env, exp.episode_steps, exp.chunk_len)
    everything = episodes + list(unit.checks)
    size = max(exp.execution.batch_episodes, len(everything))
    status(f"{unit.setting} / {method} (batch of {size})")
    keys = [episode_keys(exp.seed, unit.setting, e, chunks) for e in everything]
    records, timing = run_batch(spec, env, exp.policy, keys, replan_every=exp.replan_every, episode_steps=steps,
                                model_world=model_world, batch_size=size, mode=exp.execution.batch_mode)
    if timing["compile_s"]:
        warmup_s[f"{unit.setting}/{method}/batch{size}-{timing['mode']}"] = round(timing["compile_s"], 3)
    status(None)
    batch_info = {"size": size, "episodes": len(everything), "mode": timing["mode"],
                  "wall_s": timing["batch_wall_s"]}
    for i, (e, r) in enumerate(zip(everything, records)):
        record = {"setting": unit.setting, "method": method, "episode": e, "seed": exp.seed, "horizon": steps,
                  **r, "batch": batch_info}
        if i >= len(episodes):
            record["check"] = True
        yield record


def run_unit_remote(exp: Any, unit: WorkUnit) -> tuple[list[dict], dict, str]:
    """A whole unit in a worker: (records, warm-up seconds, worker id). The records come back together."""
    warmup: dict = {}
    records = list(unit_records(exp, unit, warmup))
    worker = f"{socket.gethostname()}:{os.getpid()}"
    for r in records:
        r["worker"] = worker
    return records, warmup, worker


# -- executors --------------------------------------------------------------------------------------

class UnitExecutor(Protocol):
    """Where a run's work units go (``make_executor``): ``run`` yields (unit, record) for every
    episode of ``units`` as it becomes available (``warmup_s`` collects compile seconds, ``status``
    reports progress), ``describe`` a JSON dict for sessions.jsonl, ``close`` frees what it holds.
    (The simulator bridges' executors, where one batch of particles is stepped, are another idea:
    ``worldmodels.executors.SimulatorExecutor``.)"""

    name: str

    def run(self, exp: Any, units: Sequence[WorkUnit], warmup_s: dict, status: Callable[[str | None], None]
            ) -> Iterator[tuple[WorkUnit, dict]]: ...

    def describe(self) -> dict: ...

    def close(self) -> None: ...


class LocalUnitExecutor:
    """Runs the units in this process, one after another, yielding each episode as it finishes."""

    name = "local"

    def run(self, exp: Any, units: Sequence[WorkUnit], warmup_s: dict, status: Callable[[str | None], None]
            ) -> Iterator[tuple[WorkUnit, dict]]:
        for unit in units:
            for record in unit_records(exp, unit, warmup_s, status):
                yield unit, record

    def describe(self) -> dict:
        return {"executor": "local", "workers": 1}

    def close(self) -> None:
        pass


class RayUnitExecutor:
    """Runs each unit as a Ray task; yields a unit's records when the unit is done (see the module doc).

    ``address=None`` or ``"local"`` starts a local cluster (``num_cpus`` CPUs, default all) unless Ray is already
    initialised in this process (then that cluster is used and left running); ``close`` shuts down only
    a cluster this executor started.
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3):
        self._ray, self._started = ensure_ray(address, num_cpus)
        self.max_retries = int(max_retries)
        options = {"num_cpus": 1, "max_retries": self.max_retries}
        self._task = self._ray.remote(**options)(run_unit_remote)
        self._inflight: dict = {}  # the refs of the units not yet collected (run's ``refs``)
        try:  # a cluster without a CPU (a head started with --num-cpus=0, no node joined yet) would never run a unit
            check_cluster_holds(self._ray, options, 1, "unit tasks")
        except ClusterTooSmallError:
            self.close()
            raise

    def describe(self) -> dict:
        resources = self._ray.cluster_resources()
        return {"executor": "ray", "cluster_cpus": resources.get("CPU"), "nodes": len(self._ray.nodes()),
                "max_retries": self.max_retries}

    def run(self, exp: Any, units: Sequence[WorkUnit], warmup_s: dict, status: Callable[[str | None], None]
            ) -> Iterator[tuple[WorkUnit, dict]]:
        ray = self._ray
        exp_ref = ray.put(exp)
        refs = {self._task.remote(exp_ref, unit): unit for unit in units}
        self._inflight = refs
        status(None)
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                unit = refs.pop(ref)
                try:
                    records, warmup, worker = ray.get(ref)
                except ray.exceptions.RayTaskError as err:  # the unit's own code raised: not retried
                    raise RuntimeError(f"{unit.describe()} failed in a Ray worker:\n{err}") from None
                except ray.exceptions.WorkerCrashedError as err:
                    raise RuntimeError(f"{unit.describe()}: its worker died {self.max_retries + 1} times "
                                       f"(max_retries={self.max_retries}): {err}") from None
                warmup_s.update({f"{k} @{worker}": v for k, v in warmup.items()})
                for record in records:
                    yield unit, record

    def close(self) -> None:
        """A stopped run (--stop-after, Ctrl-C, a failed unit) leaves nothing running: a cluster this
        executor started is shut down (which ends its tasks); on another cluster the units still
        running are cancelled, and only those. Cancelling a task that is completing at that moment
        can abort the driver (Ray 2.61, "Tried to complete task that was not pending": a race of
        cancellation and the task's reply in Ray's task manager, seen once in the suite), so finished
        units are left alone and a started cluster is not cancelled into at all."""
        if self._inflight and not self._started:
            _, running = self._ray.wait(list(self._inflight), num_returns=len(self._inflight), timeout=0)
            for ref in running:
                with contextlib.suppress(Exception):  # finished or gone in the meantime
                    self._ray.cancel(ref, force=True)
        self._inflight = {}
        if self._started:
            self._ray.shutdown()
            self._started = False


def make_executor(execution: Execution) -> UnitExecutor:
    if execution.executor == "ray":
        return RayUnitExecutor(execution.ray_address, execution.ray_num_cpus, execution.max_retries)
    return LocalUnitExecutor()


# -- the driver -------------------------------------------------------------------------------------

CHECKED_FIELDS = ("success", "num_plans", "diagnostics")


def compare_check(batched: Mapping, serial: Mapping) -> list[str]:
    """Fields in which a batched recomputation differs from the serial record (empty: identical)."""
    return [f for f in CHECKED_FIELDS if batched.get(f) != serial.get(f)]


def run_units(exp: Any, store: Any, pending: Mapping, session: dict, *, already: int, progress: bool = True,
              stop_after: int | None = None, log: Callable[[str], None] = lambda s: print(s, file=sys.stderr),
              on_episode: Callable[[dict], None] | None = None) -> dict:
    """``bench.experiment.run_experiment``'s driver: units -> executor -> the store, for every execution
    (``exp.execution``; None: the default ``Execution()``, serial units in this process)."""
    execution: Execution = exp.execution or Execution()
    units = make_units(exp, pending, execution)
    total = sum(len(v) for v in pending.values())
    executor = make_executor(execution)
    session["execution"] = {**execution.describe(), **executor.describe(), "units": len(units)}
    session["batch_checks"] = {"identical": 0, "different": []}
    checks: dict = {}
    written = 0
    bar = progress_bar(total, f"{exp.run} {exp.profile.name} ({execution.executor})", progress)

    def status(text):
        if text is None:
            bar.unpause()
        else:
            bar.set_postfix_str(text)

    def settle(key, batched):
        serial = store.load(key[0], key[1], [key[2]])
        if not serial or serial[0].get("wall_s") is None:
            return False  # the serial record is not there (yet)
        diffs = compare_check(batched, serial[0])
        if diffs:
            session["batch_checks"]["different"].append({"episode": list(key), "fields": diffs})
            warnings.warn(f"batched episode {key} differs from its serial record in {diffs} "
                          f"(batch mode {execution.batch_mode})", RuntimeWarning, stacklevel=2)
        else:
            session["batch_checks"]["identical"] += 1
        return True

    t0 = time.perf_counter()
    try:
        for unit, record in executor.run(exp, units, session["warmup_s"], status):
            key = (record["setting"], record["method"], record["episode"])
            if record.pop("check", False):
                if not settle(key, record):
                    checks[key] = record
                continue
            record["session"] = session["session"]
            store.write(record)
            written += 1
            if on_episode is not None:
                on_episode(record)
            bar.update(1)
            if key in checks:
                settle(key, checks.pop(key))
            if stop_after is not None and written >= stop_after:
                raise StopRun
    except StopRun:
        log(f"stopped after {written} new episodes (--stop-after); rerun with --resume to continue")
    finally:
        executor.close()
        bar.close()
        for key, record in checks.items():
            settle(key, record)
        session["written"] = written
        session["run_s"] = round(time.perf_counter() - t0, 3)
        store.log_session(session)
    return {"written": written, "skipped": already, "pending": total - written, "warmup_s": session["warmup_s"],
            "batch_checks": session["batch_checks"]}
