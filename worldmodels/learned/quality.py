"""How good a planner's world model is, per setting, measured against the real environment.

Works for any planner model over the benchmark's ``CloneState(inner=ToyState, rng)``: the learned
model (``worldmodels.learned.LearnedWorld``), and, as references, the simulator with redrawn noise
(``ResampledWorld``: its errors are the world's own randomness, the floor any model of it has) and
the clone (zero error by construction). Three measurements per setting, all from ``episodes``
initial states of the setting and deterministic for ``seed``:

- **one-chunk error**: real episodes of closed-loop baseline decoding (``psmc.sample_chunk`` at
  T = 0.6 from the real observation at each of the 10 boundaries); from every real boundary state
  the model predicts one chunk of the actions actually executed (one sample); reported: mean
  Euclidean error of the gripper and of the target object (table units, the table is [-1, 1]^2),
  and how often the predicted holder (nobody / which object) and the per-step success flags match;
- **ten-chunk error**: the same episodes' 10 executed chunks replayed open loop in the model from
  the initial state (one sample path); the gripper's and target object's errors after the 10th
  chunk, the holder match there, and how often the imagined success_once equals the real one;
- **imagined vs real success**: ``plans`` 10-chunk plans per initial state sampled in the model as
  a planner imagines them (the policy decodes at T = 0.6 from the *imagined* observations), then
  executed open loop in the real environment (its own random stream, as in the benchmark). Reported:
  P(imagined success), P(real success) and P(real success | imagined success), i.e. how often a plan
  that succeeds in the model succeeds in the environment (success = success_once over 80 steps).
"""
from __future__ import annotations

import json
import os
import zlib
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import psmc
from policies.atomic import atomic_open
from worldmodels.rollout import unroll

TEMPERATURE = 0.6  # the benchmark's baseline decoding temperature (paper.md 4.1)


class Rollouts(NamedTuple):
    """Real episodes: states CloneState leaves [E, C + 1, ...] (boundaries 0..C); actions float[E, C,
    K, 3] executed; success bool[E, C, K]."""

    states: Any
    actions: jax.Array
    success: jax.Array


def _stack_boundaries(s0, states):
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), s0, states)


@jax.jit
def real_rollouts(env, policy, keys) -> Rollouts:
    """Closed-loop baseline decoding in the real (clonable) environment, one episode per key."""

    def episode(key):
        k_reset, k_run = jax.random.split(key)
        s0 = env.reset(k_reset)
        act = lambda s, k: (policy.decode(psmc.sample_chunk(k, policy, env.observe(s), TEMPERATURE)), k)  # noqa: E731
        _, out = unroll(env, act, s0, jax.random.split(k_run, env.num_chunks))
        return Rollouts(_stack_boundaries(s0, out.next_states), out.actions, out.info["success"])

    return jax.vmap(episode)(keys)


def _target_pos(inner):
    return jnp.take_along_axis(inner.obj_pos, inner.target_obj[..., None, None], axis=-2)[..., 0, :]


def _errors(pred_inner, true_inner) -> dict:
    return {
        "gripper": jnp.linalg.norm(pred_inner.gripper - true_inner.gripper, axis=-1),
        "target": jnp.linalg.norm(_target_pos(pred_inner) - _target_pos(true_inner), axis=-1),
        "holder": (pred_inner.held == true_inner.held).astype(jnp.float32),
    }


@jax.jit
def one_chunk(model, rollouts: Rollouts, key) -> dict:
    """Per real transition (E x C): errors of one sampled model chunk from the true state."""
    E, C = rollouts.actions.shape[:2]
    flat = lambda x: x.reshape(E * C, *x.shape[2:])
    before = jax.tree_util.tree_map(lambda x: flat(x[:, :-1]), rollouts.states)
    after = jax.tree_util.tree_map(lambda x: flat(x[:, 1:]), rollouts.states)
    pred, info = jax.vmap(model.step)(before, flat(rollouts.actions), jax.random.split(key, E * C))
    out = _errors(pred.inner, after.inner)
    out["success_flags"] = jnp.mean(info["success"] == flat(rollouts.success), axis=-1).astype(jnp.float32)
    return out


def _open_loop(model, s0, actions, keys):
    def body(s, inp):
        a, k = inp
        s2, info = model.step(s, a, k)
        return s2, info["success"]

    return jax.lax.scan(body, s0, (actions, keys))


@jax.jit
def ten_chunk(model, rollouts: Rollouts, key) -> dict:
    """Per real episode: the executed chunks replayed open loop in the model from the initial state."""
    E, C = rollouts.actions.shape[:2]
    s0 = jax.tree_util.tree_map(lambda x: x[:, 0], rollouts.states)
    final = jax.tree_util.tree_map(lambda x: x[:, -1], rollouts.states)
    keys = jax.random.split(key, E * C).reshape(E, C, -1)
    pred, success = jax.vmap(lambda s, a, k: _open_loop(model, s, a, k))(s0, rollouts.actions, keys)
    out = _errors(pred.inner, final.inner)
    out["success_once_agrees"] = (jnp.any(success, axis=(1, 2)) == jnp.any(rollouts.success, axis=(1, 2))).astype(jnp.float32)
    return out


@jax.jit
def imagined_vs_real(env, model, policy, s0, key, plans_like) -> tuple[jax.Array, jax.Array]:
    """(imagined success_once bool[E, plans], real success_once bool[E, plans]) of plans sampled in
    ``model`` from the initial states s0 (leaves [E, ...]) and executed in ``env``. ``plans_like``:
    any array whose leading size is the number of plans per state."""
    E = jax.tree_util.tree_leaves(s0)[0].shape[0]
    G = plans_like.shape[0]

    def imagine(s, k):
        def body(state, kk):
            k_pol, k_step = jax.random.split(kk)
            actions = policy.decode(psmc.sample_chunk(k_pol, policy, model.observe(state), TEMPERATURE))
            state, info = model.step(state, actions, k_step)
            return state, (actions, info["success"])

        _, (actions, success) = jax.lax.scan(body, s, jax.random.split(k, env.num_chunks))
        real = _open_loop(env, s, actions, jax.random.split(k, env.num_chunks))[1]
        return jnp.any(success), jnp.any(real)

    keys = jax.random.split(key, E * G).reshape(E, G, -1)
    return jax.vmap(lambda s, ks: jax.vmap(lambda k: imagine(s, k))(ks))(s0, keys)


def setting_quality(env, model, policy, key, episodes: int, plans: int = 8) -> dict:
    """All three measurements for one setting (see the module docstring); plain floats."""
    k_real, k_one, k_ten, k_plan = jax.random.split(key, 4)
    roll = real_rollouts(env, policy, jax.random.split(k_real, episodes))
    one = {k: float(np.mean(v)) for k, v in one_chunk(model, roll, k_one).items()}
    ten = {k: float(np.mean(v)) for k, v in ten_chunk(model, roll, k_ten).items()}
    s0 = jax.tree_util.tree_map(lambda x: x[:, 0], roll.states)
    imagined, real = (np.asarray(x).reshape(-1) for x in imagined_vs_real(env, model, policy, s0, k_plan, jnp.zeros(plans)))
    n_imagined = int(imagined.sum())
    return {
        "episodes": episodes,
        "one_chunk": {"transitions": int(roll.actions.shape[0] * roll.actions.shape[1]), **one},
        "ten_chunk": ten,
        "plans": {"n": int(imagined.size), "imagined_success": float(imagined.mean()),
                  "real_success": float(real.mean()), "n_imagined_success": n_imagined,
                  "real_given_imagined": float((real & imagined).sum() / n_imagined) if n_imagined else None},
    }


def quality_report(env_for_setting: Callable[[str], Any], models_for_setting: Mapping[str, Callable[[str], Any]],
                   policy, settings: Sequence[str], episodes: int, seed: int = 0, plans: int = 8) -> dict:
    """{setting: {model name: setting_quality(...)}} for every setting and named model.
    ``env_for_setting(s)`` gives the clonable real environment; ``models_for_setting[name](s)`` a
    planner model over its CloneState. Every model of a setting sees the same real episodes (same key)."""
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes: expected a positive int, got {episodes!r}")
    if not isinstance(plans, int) or plans < 1:
        raise ValueError(f"plans: expected a positive int, got {plans!r}")
    out = {}
    for s in settings:
        key = jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(s.encode()) % 2**31)
        env = env_for_setting(s)
        out[s] = {name: setting_quality(env, make(s), policy, key, episodes, plans)
                  for name, make in models_for_setting.items()}
    return out


def _fmt(v, digits=3):
    return "-" if v is None else f"{v:.{digits}f}"


def quality_markdown(report: Mapping[str, Mapping[str, dict]], axes: Mapping[str, Sequence[str]] | None = None) -> str:
    """One table per model: a row per setting (and per axis mean when ``axes`` is given)."""
    models = list(next(iter(report.values())).keys()) if report else []
    lines = []
    for m in models:
        lines += [f"#### World model `{m}`", "",
                  "| setting | 1-chunk gripper err | 1-chunk target err | 1-chunk holder match | 1-chunk success flags "
                  "match | 10-chunk gripper err | 10-chunk target err | 10-chunk holder match | 10-chunk success_once "
                  "agrees | P(imagined success) | P(real success) | P(real \\| imagined) |",
                  "|---|" + "---|" * 11]
        rows = [(s, r[m]) for s, r in report.items()]
        if axes:
            for a, ss in axes.items():
                ss = [s for s in ss if s in report]
                if len(ss) > 1:
                    rows.append((f"**{a} mean**", _mean([report[s][m] for s in ss])))
        for s, q in rows:
            one, ten, pl = q["one_chunk"], q["ten_chunk"], q["plans"]
            lines.append(f"| {s} | {_fmt(one['gripper'], 4)} | {_fmt(one['target'], 4)} | {_fmt(one['holder'])} | "
                         f"{_fmt(one['success_flags'])} | {_fmt(ten['gripper'], 4)} | {_fmt(ten['target'], 4)} | "
                         f"{_fmt(ten['holder'])} | {_fmt(ten['success_once_agrees'])} | {_fmt(pl['imagined_success'])} | "
                         f"{_fmt(pl['real_success'])} | {_fmt(pl['real_given_imagined'])} |")
        lines.append("")
    return "\n".join(lines)


def _mean(qs: Sequence[dict]) -> dict:
    """Setting-averaged quality (P(real | imagined) pooled over the settings' plans)."""
    avg = lambda block, k: float(np.mean([q[block][k] for q in qs]))
    n_img = sum(q["plans"]["n_imagined_success"] for q in qs)
    both = sum((q["plans"]["real_given_imagined"] or 0.0) * q["plans"]["n_imagined_success"] for q in qs)
    return {
        "one_chunk": {k: avg("one_chunk", k) for k in ("gripper", "target", "holder", "success_flags")},
        "ten_chunk": {k: avg("ten_chunk", k) for k in ("gripper", "target", "holder", "success_once_agrees")},
        "plans": {"imagined_success": avg("plans", "imagined_success"), "real_success": avg("plans", "real_success"),
                  "real_given_imagined": both / n_img if n_img else None},
    }


def write_quality_report(out_dir, env_for_setting, models_for_setting, policy, settings: Sequence[str],
                         episodes: int, seed: int, model_info: Mapping, axes: Mapping | None = None) -> dict:
    """``quality_report`` written to ``out_dir/model_quality.json`` (+ ``.md``), or read back when
    that file already holds the same model, seed, episodes and settings (a resumed run)."""
    path = os.path.join(out_dir, "model_quality.json")
    wanted = {"model": dict(model_info), "seed": seed, "episodes": episodes, "models": list(models_for_setting)}
    if os.path.exists(path):
        with open(path) as f:
            old = json.load(f)
        if {k: old.get(k) for k in wanted} == json.loads(json.dumps(wanted)) and set(settings) <= set(old["settings"]):
            return old
    report = quality_report(env_for_setting, models_for_setting, policy, settings, episodes, seed)
    doc = {**wanted, "settings": report}
    for name, text in (("model_quality.json", json.dumps(doc, indent=1, sort_keys=True)),
                       ("model_quality.md", "### Planner world model quality per setting\n\n"
                        + f"{episodes} real episodes per setting (baseline decoding), 8 imagined plans per initial "
                          "state; errors in table units; see worldmodels/learned/quality.py.\n\n"
                        + quality_markdown(report, axes))):
        with atomic_open(os.path.join(out_dir, name)) as f:
            f.write(text)
    return doc
