"""Whole closed-loop episodes as one jitted program over a batch of episodes (pure-JAX worlds).

The serial runner (``bench.runner.run_episode``) is a Python loop of jitted calls: reset, then at
every chunk boundary either a planner call or the next chunk of the current plan, the plan brought to
the host in between. For a world that is pure JAX (toy, tabular, learned) the same episode is one
function: reset, then ``ceil(C / r)`` plan blocks (``r = min(replan_every, L)``, L the plan length:
1 for decoding, P for the planners), each block one planner call and the first r chunks of its plan
executed in the environment (``lax.scan`` over blocks and chunks). A batch of B episodes is one
compiled program, called once; the keys are the serial runner's (``bench.runner.episode_keys``:
common random numbers), so the episodes are the same.

``mode`` says how the batch is laid out inside the program:

- ``"map"`` (default): ``lax.map`` over the episodes. Every operation keeps the serial runner's shapes
  (N particles per episode), so episodes, per-step success flags and planner diagnostics are bit for
  bit the serial runner's (tested for decoding, psmc and mh). On a CPU this is as fast as vmap: the
  planners already fill the vector units with their N particles; what the program saves is the
  per-chunk dispatch, host transfer and Python work of the serial loop.
- ``"vmap"``: ``jax.vmap`` over the episodes (one vectorised computation; what an accelerator wants).
  XLA picks its reduction and dot kernels by shape (measured here: a logsumexp over 256 bins or a
  [M, 256] x [256, 256] product gives other last bits for another batch size), so float diagnostics
  (ESS) can differ from the serial runner's in the last bits, and a near-tie in a sampled token or a
  resampling step can then, rarely, resolve differently. Use it where speed matters more than
  bit-identity with serial runs.

Shapes: B episodes, C chunks of K low-level steps, J token slots, ``n_plans = ceil(C / r)``.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from bench.methods import MethodSpec, planner_function
from bench.runner import EpisodeKeys, check_replan_every
from worldmodels.rollout import unroll

BATCH_MODES = ("map", "vmap")


class EpisodeBatch(NamedTuple):
    """What one batch program returns (host numpy arrays after ``run_batch``)."""

    success: Any      # bool[B, C * K] per low-level step success flags
    diagnostics: Any  # dict name -> float32[B, n_plans], the planner's diagnostics of every plan
    final_state: Any  # pytree [B, ...] the environment's state after the last chunk


def plan_block(replan_every: int, plan_chunks: int) -> int:
    """r: chunks executed per plan (the serial runner replans when ``used >= min(replan_every, L)``)."""
    return min(int(replan_every), int(plan_chunks))


def _episode(fn: Callable, block: int, num_chunks: int, policy, env, model_world, reset_key, env_keys,
             plan_keys, params):
    """One closed-loop episode, the serial runner's protocol as a traced function.

    reset_key uint32[2]; env_keys, plan_keys uint32[C, 2] (``EpisodeKeys``). Plans are drawn at the
    boundaries m = 0, r, 2r, ... with ``plan_keys[m]``; chunk m executes with ``env_keys[m]``.
    """
    state = env.reset(reset_key)

    def run_block(state, plan_key, chunk_keys):
        tokens, diag = fn(plan_key, policy, model_world, state, params)

        execute = lambda s, xs: (policy.decode(tokens[xs[0]]), xs[1])  # noqa: E731 - chunk j of the plan, its key
        state, out = unroll(env, execute, state, (jnp.arange(chunk_keys.shape[0]), chunk_keys))
        return state, (out.info["success"], diag)

    num_full, rest = divmod(num_chunks, block)
    blocks_env = env_keys[: num_full * block].reshape((num_full, block) + env_keys.shape[1:])
    state, (success, diag) = jax.lax.scan(lambda s, xs: run_block(s, *xs), state,
                                          (plan_keys[0: num_full * block: block], blocks_env))
    success = success.reshape((num_full * block,) + success.shape[2:])
    if rest:  # a last, shorter block: replan once more and execute the remaining chunks
        state, (tail, tail_diag) = run_block(state, plan_keys[num_full * block], env_keys[num_full * block:])
        success = jnp.concatenate([success, tail], axis=0)
        diag = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]), diag, tail_diag)
    return EpisodeBatch(success.reshape(-1), diag, state)


def _batch(policy, env, model_world, reset_keys, env_keys, plan_keys, params, *, fn, block, num_chunks, mode):
    """B episodes in one program: reset_keys uint32[B, 2], env_keys / plan_keys uint32[B, C, 2]."""

    def one(reset_key, env_key, plan_key):
        return _episode(fn, block, num_chunks, policy, env, model_world, reset_key, env_key, plan_key, params)

    if mode == "vmap":
        return jax.vmap(one)(reset_keys, env_keys, plan_keys)
    return jax.lax.map(lambda ks: one(*ks), (reset_keys, env_keys, plan_keys))


_batch_jit = jax.jit(_batch, static_argnames=("fn", "block", "num_chunks", "mode"))
_COMPILED: dict = {}


def _signature(args) -> tuple:
    leaves, treedef = jax.tree_util.tree_flatten(args)
    return (str(treedef),) + tuple(str(jax.typeof(x)) for x in leaves)


def compiled_program(policy, env, model_world, keys: EpisodeKeys, params, *, fn, block, num_chunks, mode):
    """The compiled batch program for these shapes (compiled once per shape and kept), and whether
    this call compiled it. ``alpha``, ``ess_threshold`` and temperatures are traced leaves of
    ``params``: a new value reuses the program."""
    args = (policy, env, model_world, keys.reset, keys.env, keys.plan, params)
    key = (fn, block, num_chunks, mode) + _signature(args)
    fresh = key not in _COMPILED
    if fresh:
        _COMPILED[key] = _batch_jit.lower(*args, fn=fn, block=block, num_chunks=num_chunks, mode=mode).compile()
    return _COMPILED[key], fresh


def stack_keys(keys: Sequence[EpisodeKeys], size: int | None = None) -> EpisodeKeys:
    """EpisodeKeys with a leading batch axis; padded to ``size`` by repeating the last episode's keys
    (so a short last batch reuses the program compiled for full batches)."""
    keys = list(keys)
    if not keys:
        raise ValueError("keys: at least one episode is needed")
    if size is not None:
        if size < len(keys):
            raise ValueError(f"size ({size}) is smaller than the number of episodes ({len(keys)})")
        keys = keys + [keys[-1]] * (size - len(keys))
    return EpisodeKeys(*(np.stack([getattr(k, f) for k in keys]) for f in EpisodeKeys._fields))


def run_batch(spec: MethodSpec, env: Any, policy: Any, keys: Sequence[EpisodeKeys], *, replan_every: int,
              episode_steps: int, model_world: Any = None, batch_size: int | None = None,
              mode: str = "map") -> tuple[list[dict], dict]:
    """Runs the episodes of ``keys`` with method ``spec`` as one program; returns (records, timing).

    records: one dict per episode with the serial runner's fields (``success`` list of 0/1 of length
    ``episode_steps``, ``num_plans``, ``diagnostics`` averaged over the episode's plans exactly as
    the runner averages them) and ``wall_s = None``: a batched episode has no wall clock of its own
    (latency comes from serially run episodes; see ``bench.executors``). timing: ``compile_s`` (0 if
    the program was compiled before), ``batch_wall_s`` (the program call, host transfer included),
    ``batch_size`` (padded size) and ``mode``.
    """
    if mode not in BATCH_MODES:
        raise ValueError(f"mode must be one of {BATCH_MODES}, got {mode!r}")
    model_world = env if model_world is None else model_world
    check_replan_every(replan_every, spec.plan_chunks, spec.name)
    num = len(keys)
    size = num if batch_size is None else int(batch_size)
    if size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
    stacked = stack_keys(keys, size)
    num_chunks = stacked.env.shape[1]
    block = plan_block(replan_every, spec.plan_chunks)
    fn, params = planner_function(spec)
    t0 = time.perf_counter()
    program, fresh = compiled_program(policy, env, model_world, stacked, params, fn=fn, block=block,
                                      num_chunks=num_chunks, mode=mode)
    compile_s = time.perf_counter() - t0 if fresh else 0.0
    t0 = time.perf_counter()
    out = jax.device_get(program(policy, env, model_world, stacked.reset, stacked.env, stacked.plan, params))
    wall = time.perf_counter() - t0
    success = np.asarray(out.success, dtype=bool)
    if success.shape[1] < episode_steps:
        raise ValueError(f"the world produced {success.shape[1]} success flags over {num_chunks} chunks, "
                         f"fewer than episode_steps={episode_steps}")
    num_plans = math.ceil(num_chunks / block)
    records = []
    for b in range(num):
        sums: dict[str, float] = {}
        for i in range(num_plans):  # the serial runner's accumulation: float(v) summed in plan order
            for k, v in out.diagnostics.items():
                sums[k] = sums.get(k, 0.0) + float(v[b, i])
        records.append({
            "success": [int(s) for s in success[b, :episode_steps]],
            "wall_s": None,
            "num_plans": num_plans,
            "diagnostics": {k: v / num_plans for k, v in sums.items()},
        })
    timing = {"compile_s": compile_s, "batch_wall_s": wall, "batch_size": size, "episodes": num, "mode": mode}
    return records, timing
