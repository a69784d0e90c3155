"""bench/perf/torch_reference.py: the eager torch Algorithm A1 computes what psmc computes.

- the toy world's transition, fed the JAX world's own noise, matches ToyWorld.step (float32 tolerance);
- the MLP chunk head and the bin decoding match policies.mlp / policies.binned;
- the incremental weight and systematic resampling match psmc's for the same tokens / uniform;
- on a small tabular problem, the torch sampler's plan law and evidence agree with psmc.exact.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import psmc
from bench.perf import torch_reference as tr
from policies.torch_mlp import TorchMLPHead
from psmc import chunk_distribution as cd
from tests.helpers.smc_asymptotics import asymptotics, evidence_tolerance, limiting_schedules, tv_tolerance
from tests.helpers.tabular_problems import assert_tolerance_has_power, neighbour_laws, random_problem
from worldmodels.toy import CHUNK_LEN, make_world


def _jax_chunk_noise(key):
    """The per-step noise ToyWorld.step draws from ``key`` (same splits as ToyWorld.step / step_once)."""

    def one(k):
        k_rep, k_motion, k_grasp, k_slip = jax.random.split(k, 4)
        return {"rep": jax.random.uniform(k_rep, (2,), minval=-1.0, maxval=1.0),
                "eps": jax.random.normal(k_motion, (2,)),
                "grasp": jax.random.uniform(k_grasp, minval=1e-38), "slip": jax.random.uniform(k_slip)}

    return jax.vmap(one)(jax.random.split(key, CHUNK_LEN))  # leaves [K, ...]


_batched_noise = jax.jit(jax.vmap(_jax_chunk_noise))  # leaves [N, K, ...]


def _stack_noise(keys):
    noise = {f: np.asarray(v) for f, v in _batched_noise(keys).items()}
    return [{f: torch.as_tensor(v[:, s].copy()) for f, v in noise.items()} for s in range(CHUNK_LEN)]


def test_toy_transition_matches_jax_for_the_same_noise():
    world = make_world("training")
    tw = tr.TorchToyWorld(world)
    n = 32
    states = jax.vmap(world.reset)(jax.random.split(jax.random.key(0), n))
    # start on the grasp point so grasps, carrying, slips, drops, settles and pushes all happen
    offsets = world.grasp_offset[states.obj_id[:, 0]]
    states = states._replace(gripper=states.obj_pos[:, 0] + offsets
                             + 0.02 * jax.random.normal(jax.random.key(1), (n, 2)))
    # one compiled program for every setting (its numbers are array leaves of the world)
    step = jax.jit(lambda w, s, a, k: jax.vmap(w.step)(s, a, k))
    ts = tr.TorchToyWorld.state_from_jax(states)
    ever_held = np.zeros(n, bool)
    for chunk in range(3):
        acts = jax.random.uniform(jax.random.key(10 + chunk), (n, CHUNK_LEN, 3), minval=-1.0, maxval=1.0)
        if chunk == 0:  # stay on the grasp point and close: one grasp attempt per particle
            acts = acts.at[:, :, :2].multiply(0.05).at[:, :, 2].set(1.0)
        keys = jax.random.split(jax.random.key(20 + chunk), n)
        states, info = step(world, states, acts, keys)
        ts, tinfo = tw.step(ts, torch.as_tensor(np.array(acts)), _stack_noise(keys))
        for field in tr.TorchToyWorld.FIELDS:
            a, b = np.asarray(getattr(states, field)), ts[field].numpy()
            # float32 ops in a different order: 1e-5 absolute on positions in [-1, 1]
            np.testing.assert_allclose(a.astype(np.float64), b.astype(np.float64), atol=1e-5, err_msg=field)
        np.testing.assert_allclose(np.asarray(info["log_prob"]), tinfo["log_prob"].numpy(), rtol=1e-5, atol=1e-3)
        np.testing.assert_array_equal(np.asarray(info["success"]), tinfo["success"].numpy())
        ever_held |= np.asarray(states.held) >= 0
    assert ever_held.sum() >= 5, "the comparison must cover grasping (too few particles ever held an object)"
    # the mid-episode reposition at step 5 (and the drop it causes), from the same start states
    rep = make_world("mid_episode_reposition")
    start = states._replace(t=jnp.zeros_like(states.t))
    keys = jax.random.split(jax.random.key(30), n)
    acts = jax.random.uniform(jax.random.key(31), (n, CHUNK_LEN, 3), minval=-1.0, maxval=1.0)
    got, _ = step(rep, start, acts, keys)
    want, _ = tr.TorchToyWorld(rep).step(tr.TorchToyWorld.state_from_jax(start), torch.as_tensor(np.array(acts)),
                                         _stack_noise(keys))
    for field in ("obj_pos", "held", "gripper"):
        np.testing.assert_allclose(np.asarray(getattr(got, field)).astype(np.float64),
                                   want[field].numpy().astype(np.float64), atol=1e-5, err_msg=field)
    # the observation, with the JAX world's pattern indices, in settings whose corruption uses them
    def indices(s):
        key = jax.random.fold_in(jax.random.wrap_key_data(s.obs_key), s.t)
        k_tex, k_noise = jax.random.split(key)
        return jax.random.randint(k_tex, (2,), 0, 16), jax.random.randint(k_noise, (), 0, 16)

    tex, nz = jax.vmap(indices)(states)
    observe = jax.jit(lambda w, s: jax.vmap(w.observe)(s))
    for setting in ("dynamic_texture_strong", "dynamic_noise_strong"):
        shifted = make_world(setting)
        tobs = tr.TorchToyWorld(shifted).observe(tr.TorchToyWorld.state_from_jax(states),
                                                 torch.as_tensor(np.array(tex)).long(),
                                                 torch.as_tensor(np.array(nz)).long())
        np.testing.assert_allclose(np.asarray(observe(shifted, states)), tobs.numpy(), atol=1e-5, err_msg=setting)


def test_chunk_head_and_decoding_match_jax():
    from policies import mlp
    from policies.binned import make_policy

    cfg = mlp.MLPConfig(obs_dim=52, fine_index=(4, 5, 6), hidden=64, slot_embed=8)
    pol = make_policy(mlp.init(jax.random.key(3), cfg), [-0.5, -1.0, -1.0], [0.5, 1.0, 1.0], fine_index=(4, 5, 6))
    obs = jax.random.normal(jax.random.key(4), (16, 52))
    logits = jax.jit(jax.vmap(pol.logits))(obs)
    tp = TorchMLPHead(pol)
    # float32 matmuls of different libraries: 1e-4 relative to logits of size ~10
    np.testing.assert_allclose(np.asarray(logits), tp(torch.as_tensor(np.array(obs))).numpy(), atol=1e-3, rtol=1e-4)
    tokens = jax.random.randint(jax.random.key(5), (16, 24), 0, 256)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(pol.decode))(tokens)),
                               tp.decode(torch.as_tensor(np.array(tokens)).long()).numpy(), atol=1e-6)


def test_incremental_weight_and_resampling_match_psmc():
    logits = jax.random.normal(jax.random.key(6), (32, 24, 256)) * 3.0
    tokens = jax.random.randint(jax.random.key(7), (32, 24), 0, 256)
    a = 1.75
    want = jax.jit(jax.vmap(lambda z, t: a * cd.chunk_log_prob_of_logits(z, t) - cd.chunk_log_prob_of_logits(a * z, t)))(
        logits, tokens)
    got, _, _ = tr.incremental_log_weight(torch.as_tensor(np.array(logits)), torch.as_tensor(np.array(tokens)).long(), a)
    np.testing.assert_allclose(np.asarray(want), got.numpy(), rtol=1e-4, atol=1e-2)
    log_w = jax.random.normal(jax.random.key(8), (200,)) * 2.0
    key = jax.random.key(9)
    u = float(jax.random.uniform(key, ()))  # the one uniform psmc.systematic_resample draws
    idx = jax.jit(psmc.systematic_resample, static_argnums=2)(key, log_w, 200)
    tidx = tr.systematic_resample(torch.softmax(torch.as_tensor(np.array(log_w)), 0), 200, torch.tensor(u))
    # identical up to float32 cumsum rounding at a bin edge: allow 1% of positions to differ by one
    diff = np.abs(np.asarray(idx) - tidx.numpy())
    assert diff.max() <= 1 and (diff > 0).mean() <= 0.01


@pytest.mark.parametrize("seed", [3])
def test_torch_sampler_targets_the_exact_power_distribution(seed):
    prob = random_problem(seed, num_states=2, num_slots=2, num_bins=2)
    horizon, alpha, runs, n = 2, 2.5, 300, 128
    log_target, log_z = psmc.exact.power_target(prob.logits, prob.transition, 0, horizon, alpha)
    # Tolerances from the nominal N x runs and the known law (multinomial-resampling CLT over the
    # schedules kappa = 0.5 may follow: conservative for systematic), with power against the
    # nearest wrong laws (low-temperature decoding at 1/alpha, alpha -/+ 0.75).
    laws = [asymptotics(prob, horizon, alpha, 7, s) for s in limiting_schedules(prob, horizon, alpha, 7, 2, 0.5)]
    tol = tv_tolerance(laws, n, runs)
    assert_tolerance_has_power(tol, log_target, neighbour_laws(prob, horizon, alpha))
    policy = tr.TorchTabularPolicy(prob.logits)
    world = tr.TorchTabularWorld(np.log(np.maximum(prob.transition, 1e-300)), prob.num_bins)
    torch.manual_seed(seed)
    config = psmc.PowerSMCConfig(num_particles=n, horizon=horizon, alpha=alpha)  # kappa 0.5, ramp 7, checks every 2
    plans, weights, evid = [], [], []
    for _ in range(runs):
        out = tr.torch_power_smc(policy, world, {"s": torch.tensor(0)}, config)
        plans.append(out["tokens"].numpy())
        weights.append(out["log_weights"].numpy())
        evid.append(out["log_evidence"])
    hist = psmc.exact.weighted_plan_histogram(np.stack(plans), np.stack(weights), prob.num_bins)
    assert psmc.exact.total_variation(log_target, hist) < tol
    # exp(log_evidence) is unbiased for Z (ramp R = 7 > P = 2: the final exact correction is used)
    z_ratio = np.exp(np.asarray(evid) - log_z)
    assert abs(z_ratio.mean() - 1.0) < evidence_tolerance(laws, n, runs)
