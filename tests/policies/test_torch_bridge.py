"""policies.torch_bridge.TorchChunkPolicy: a torch forward as a ChunkPolicy under jit / vmap / psmc.

Counts torch calls (one per chunk for all particles), checks parity of the torch port of the binned
MLP head with the JAX head (logits and the whole power_smc plan), wrong shapes, NaN drop-out, dtypes,
the static module, and runs the README's "bring your own torch VLA" section as written.
"""
from __future__ import annotations

import re
import runpy
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import psmc
from policies import mlp
from policies.binned import BinnedChunkPolicy, make_policy
from policies.torch_bridge import PolicyDecode, TorchChunkPolicy, _to_torch
from policies.torch_mlp import TorchMLPHead, torch_mlp_policy
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld
from tests.helpers.paths import ROOT



class Counting(torch.nn.Module):
    """A torch module that records the batch size of every call, then runs ``inner``."""

    def __init__(self, inner):
        super().__init__()
        self.inner, self.calls = inner, []

    def forward(self, obs):
        self.calls.append(int(obs.shape[0]))
        return self.inner(obs)


class TinyPointWorld(NamedTuple):
    """float[2] state; K = 2 steps of 2-d moves with key-driven noise; obs = (state, 1, 1)."""

    def observe(self, state):
        return jnp.concatenate([state, jnp.ones(2)])

    def step(self, state, actions, key):
        nxt = state + 0.1 * jnp.sum(actions, 0) + 0.01 * jax.random.normal(key, (2,))
        return nxt, {"success": jnp.full((2,), jnp.linalg.norm(nxt) < 0.2)}


SMALL = mlp.MLPConfig(obs_dim=4, hidden=32, slot_embed=8, chunk_len=2, action_dim=2, num_bins=16)


def _small_jax_policy(seed=0) -> BinnedChunkPolicy:
    return make_policy(mlp.init(jax.random.key(seed), SMALL), -np.ones(2), np.ones(2))


def _counting_bridge(jax_policy):
    head = Counting(TorchMLPHead(jax_policy))
    return head, TorchChunkPolicy(head, slots=jax_policy.num_slots, bins=jax_policy.num_bins,
                                  decode=PolicyDecode(jax_policy))


CFG = psmc.PowerSMCConfig(num_particles=16, horizon=4, alpha=2.5, ramp_chunks=3, resample_every=2)
S0 = jnp.array([0.5, -0.3])


def test_power_smc_is_one_torch_forward_of_batch_n_per_chunk_and_matches_the_jax_head():
    jax_pol = _small_jax_policy()
    head, pol = _counting_bridge(jax_pol)
    key = jax.random.key(3)
    out = jax.jit(psmc.power_smc)(key, pol, TinyPointWorld(), S0, CFG)
    jax.block_until_ready(out)
    assert head.calls == [CFG.num_particles] * CFG.horizon, head.calls
    ref = jax.jit(psmc.power_smc)(key, jax_pol, TinyPointWorld(), S0, CFG)
    np.testing.assert_array_equal(np.asarray(out.tokens), np.asarray(ref.tokens))
    np.testing.assert_allclose(np.asarray(out.log_weights), np.asarray(ref.log_weights), atol=1e-5)
    # a second call runs the compiled program: P more forwards, no retrace-time calls
    jax.block_until_ready(jax.jit(psmc.power_smc)(jax.random.key(4), pol, TinyPointWorld(), S0, CFG))
    assert head.calls == [CFG.num_particles] * (2 * CFG.horizon)


def test_nested_vmap_is_one_call_of_the_flattened_batch():
    jax_pol = _small_jax_policy()
    head, pol = _counting_bridge(jax_pol)
    keys = jax.random.split(jax.random.key(0), 3)
    out = jax.jit(jax.vmap(psmc.power_smc, in_axes=(0, None, None, None, None)))(keys, pol, TinyPointWorld(), S0, CFG)
    jax.block_until_ready(out)
    assert head.calls == [3 * CFG.num_particles] * CFG.horizon
    assert out.tokens.shape == (3, CFG.num_particles, CFG.horizon, jax_pol.num_slots)
    # vmapped over keys with ONE observation: the observation is not batched, so one call of 1
    head.calls.clear()
    obs = TinyPointWorld().observe(S0)
    toks = jax.jit(jax.vmap(psmc.sample_chunk, in_axes=(0, None, None, None)))(keys, pol, obs, 0.6)
    assert toks.shape == (3, jax_pol.num_slots) and head.calls == [1]


def test_mh_plan_and_sample_chunk_work_unchanged_and_match_the_jax_head():
    jax_pol = _small_jax_policy(1)
    _, pol = _counting_bridge(jax_pol)
    cfg = psmc.MHConfig(horizon=3, block_size=3, num_steps=6, alpha=2.5, temperature=0.6)
    key = jax.random.key(5)
    a = jax.jit(psmc.mh_plan)(key, pol, TinyPointWorld(), S0, cfg)
    b = jax.jit(psmc.mh_plan)(key, jax_pol, TinyPointWorld(), S0, cfg)
    np.testing.assert_array_equal(np.asarray(a.tokens), np.asarray(b.tokens))
    obs = TinyPointWorld().observe(S0)
    np.testing.assert_array_equal(np.asarray(psmc.sample_chunk(key, pol, obs, 0.6)),
                                  np.asarray(psmc.sample_chunk(key, jax_pol, obs, 0.6)))
    np.testing.assert_allclose(np.asarray(pol.decode(jnp.arange(4))), np.asarray(jax_pol.decode(jnp.arange(4))))


def test_toy_head_parity_logits_and_power_smc_plan():
    """The torch port of the toy benchmark's head (52 obs, fine features, 24 x 256) against the JAX head.

    Tolerance: |dz| <= 2e-6 * max(1, max |z|) per observation. Both compute the same float32
    expression; XLA and torch (oneDNN) sum the matmul products (52 to 768 terms) in different orders,
    so each logit differs by a few float32 ulps of the partial sums (eps = 1.2e-7; measured here
    ~2.5e-7 relative). With the same key the plans are equal: a token flips only if a uniform falls
    within ~1e-6 of a CDF edge (probability ~1e-6 per draw, 64 x 10 x 24 draws here); fixed keys.
    Log weights are sums of ~P x J = 240 terms a_m z of size up to ~25, so float32 rounding leaves
    them ~eps x 240 x 25 = 7e-4 apart at worst (measured 1.2e-4): atol 1e-3.
    """
    from worldmodels.toy import make_world

    world = make_world("training")
    cfg = mlp.MLPConfig(fine_index=(4, 5))
    jax_pol = make_policy(mlp.init(jax.random.key(7), cfg), -np.ones(3), np.ones(3), fine_index=(4, 5))
    pol = torch_mlp_policy(jax_pol)
    states = jax.jit(jax.vmap(world.reset))(jax.random.split(jax.random.key(1), 32))  # jitted: 1 program, not ~100 eager ops
    obs = jax.jit(jax.vmap(world.observe))(states)
    z_jax = np.asarray(jax.jit(jax.vmap(jax_pol.logits))(obs))
    z_torch = np.asarray(jax.jit(jax.vmap(pol.logits))(obs))
    scale = np.maximum(1.0, np.abs(z_jax).max(axis=(1, 2)))
    rel = np.abs(z_torch - z_jax).max(axis=(1, 2)) / scale
    assert rel.max() <= 2e-6, rel.max()
    s0 = jax.tree.map(lambda x: x[0], states)
    key = jax.random.key(11)
    psmc_cfg = psmc.PowerSMCConfig(num_particles=64, horizon=10)
    a = jax.jit(psmc.power_smc)(key, pol, world, s0, psmc_cfg)
    b = jax.jit(psmc.power_smc)(key, jax_pol, world, s0, psmc_cfg)
    np.testing.assert_array_equal(np.asarray(a.tokens), np.asarray(b.tokens))
    np.testing.assert_allclose(np.asarray(a.log_weights), np.asarray(b.log_weights), atol=1e-3)
    np.testing.assert_allclose(float(a.log_evidence), float(b.log_evidence), rtol=1e-5)


class WrongShape(torch.nn.Module):
    def forward(self, obs):
        return torch.zeros(obs.shape[0], 4, 17)


def test_wrong_logits_shape_is_refused_naming_j_and_b():
    pol = TorchChunkPolicy(WrongShape(), slots=4, bins=16, decode=lambda t: t)
    obs = jnp.ones(4)
    message = r"expected \[n, J, B\] = \[1, 4, 16\] \(per observation float\[J, B\] with J = slots = 4, B = bins = 16\)"
    with pytest.raises(ValueError, match=message):
        pol.logits(obs)  # eager: a plain ValueError
    with pytest.raises(Exception, match=r"float\[J, B\] with J = slots = 4, B = bins = 16"):
        jax.block_until_ready(jax.jit(psmc.power_smc)(jax.random.key(0), pol, TinyPointWorld(), S0, CFG))
    not_a_tensor = TorchChunkPolicy(lambda obs: obs.numpy(), slots=4, bins=16, decode=lambda t: t)
    with pytest.raises(ValueError, match=r"forward: expected a torch.Tensor of logits"):
        not_a_tensor.logits(obs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(slots=0, bins=16), "slots"), (dict(slots=4, bins=2.5), "bins"), (dict(slots=True, bins=16), "slots"),
    (dict(slots=4, bins=16, dtype=torch.int32), "dtype"),
])
def test_bad_arguments_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        TorchChunkPolicy(WrongShape(), decode=lambda t: t, **kwargs)
    with pytest.raises(ValueError, match=r"^forward:"):
        TorchChunkPolicy("not callable", slots=4, bins=16, decode=lambda t: t)
    with pytest.raises(ValueError, match=r"^decode:"):
        TorchChunkPolicy(WrongShape(), slots=4, bins=16, decode=None)


class TableLookup(torch.nn.Module):
    """logits = table[state]: the torch twin of policies.tabular.TabularPolicy."""

    def __init__(self, table):
        super().__init__()
        self.register_buffer("table", torch.as_tensor(np.asarray(table)))

    def forward(self, obs):
        return self.table[obs.long()]


def _tabular_world():  # as in tests/psmc/test_robustness.py: chunk 0 from state 0 leads to state 1 or 2
    t = np.zeros((3, 2, 3))
    t[0, 0, 1] = t[0, 1, 2] = 1.0
    t[1, :, 1] = t[2, :, 2] = 1.0
    return TabularWorld.from_probs(t, num_bins=2)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_logits_from_torch_drop_particles_exactly_as_from_jax(bad):
    table = np.zeros((3, 1, 2), np.float32)
    table[1, 0, 0] = bad  # state 1 (reached by token 0 of chunk 0) has invalid logits
    cfg = psmc.PowerSMCConfig(num_particles=32, horizon=3, alpha=2.0, ramp_chunks=2, resample_every=1)
    pol = TorchChunkPolicy(TableLookup(table), slots=1, bins=2, decode=lambda t: t)
    key = jax.random.key(1)
    out = jax.jit(psmc.power_smc)(key, pol, _tabular_world(), jnp.int32(0), cfg)
    ref = jax.jit(psmc.power_smc)(key, TabularPolicy(jnp.asarray(table)), _tabular_world(), jnp.int32(0), cfg)
    for leaf in (out.log_weights, out.ess, out.log_evidence, out.incremental_log_weights):
        assert not bool(jnp.any(jnp.isnan(leaf)))
    weights = np.exp(np.asarray(out.log_weights))
    first = np.asarray(out.tokens[:, 0, 0])
    assert (first == 0).any() and np.all(weights[first == 0] == 0.0)  # those particles dropped out
    np.testing.assert_array_equal(np.asarray(out.tokens), np.asarray(ref.tokens))
    np.testing.assert_array_equal(np.asarray(out.log_weights), np.asarray(ref.log_weights))
    assert float(out.log_evidence) == float(ref.log_evidence) and not bool(out.degenerate)


def test_bfloat16_module_runs_in_bfloat16_and_returns_float32_logits():
    jax_pol = _small_jax_policy(2)
    seen = []

    class Spy(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, obs):
            seen.append(obs.dtype)
            return self.inner(obs)

    bf16 = TorchChunkPolicy(Spy(TorchMLPHead(jax_pol).to(torch.bfloat16)), slots=4, bins=16,
                            decode=PolicyDecode(jax_pol))
    assert bf16.dtype == torch.bfloat16 and bf16.device == torch.device("cpu")
    obs = jax.random.normal(jax.random.key(0), (8, 4))
    z = jax.jit(jax.vmap(bf16.logits))(obs)
    z32 = jax.vmap(jax_pol.logits)(obs)
    assert z.dtype == jnp.float32 and seen == [torch.bfloat16]
    # bfloat16 keeps 8 bits of mantissa (eps 2^-8 = 0.0039); three layers of rounding: 5% of the scale
    assert float(jnp.max(jnp.abs(z - z32))) <= 0.05 * max(1.0, float(jnp.max(jnp.abs(z32))))


def test_observations_enter_torch_by_dlpack_without_a_copy():
    x = jnp.arange(12.0, dtype=jnp.float32).reshape(3, 4)
    t = _to_torch(x, torch.device("cpu"), torch.float32)
    assert t.data_ptr() == x.unsafe_buffer_pointer()  # the same memory: DLPack, zero-copy
    assert _to_torch(x, torch.device("cpu"), torch.bfloat16).dtype == torch.bfloat16  # cast when needed
    assert _to_torch(jnp.arange(3), torch.device("cpu"), torch.bfloat16).dtype == torch.int32  # ints stay


def test_the_module_is_static_one_compile_per_module_and_weights_are_traced_leaves():
    traces = []

    def plan(key, policy):
        traces.append(1)
        return psmc.power_smc(key, policy, TinyPointWorld(), S0, CFG).tokens

    f = jax.jit(plan)
    jax_pol = _small_jax_policy()
    head = TorchMLPHead(jax_pol)
    f(jax.random.key(0), TorchChunkPolicy(head, slots=4, bins=16, decode=PolicyDecode(jax_pol)))
    # a new policy object around the SAME module, new decode bounds (traced leaves): no retrace
    other_bounds = jax_pol._replace(action_low=-2 * jnp.ones(2))
    f(jax.random.key(1), TorchChunkPolicy(head, slots=4, bins=16, decode=PolicyDecode(other_bounds)))
    assert len(traces) == 1
    # a new module (new weights) is a new static part: one more compile
    f(jax.random.key(1), TorchChunkPolicy(TorchMLPHead(_small_jax_policy(5)), slots=4, bins=16,
                                          decode=PolicyDecode(jax_pol)))
    assert len(traces) == 2
    leaves = jax.tree_util.tree_leaves(TorchChunkPolicy(head, slots=4, bins=16, decode=PolicyDecode(jax_pol)))
    assert len(leaves) == len(jax.tree_util.tree_leaves(jax_pol))  # the module is not among them
    assert "0x" not in str(jax.tree_util.tree_structure(TorchChunkPolicy(head, slots=4, bins=16,
                                                                         decode=lambda t: t)))


def test_readme_torch_section_runs_as_written(capsys):
    readme = (ROOT / "README.md").read_text()
    section = readme.split("<!-- section: torch -->")[1].split("<!-- /section: torch -->")[0]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert block == (ROOT / "examples" / "torch_vla.py").read_text()
    assert len(block.splitlines()) <= 10  # the ten lines the README keeps
    runpy.run_path(str(ROOT / "examples" / "torch_vla.py"), run_name="__main__")
    assert capsys.readouterr().out.startswith("(10, 24)")  # plan int32[P=10, J=24]


def test_perf_section_measures_the_bridge_and_renders(tmp_path):
    """bench perf's torch_bridge section on a small world (the toy world's compile is what makes
    `python -m bench perf --sections torch_bridge` slow; the code path is the same)."""
    from bench import perf
    from bench.perf import report as perf_report
    from bench.perf import torch_bridge as perf_torch_bridge

    env = perf.PerfEnv(TinyPointWorld(), S0, {"random": _small_jax_policy()}, "random", "a random head",
                       perf.PROFILES["tiny"])
    r = perf_torch_bridge.measure(env)
    assert r["torch_calls_per_plan"] == [8] * 3 and r["same_plan_as_jax"]
    assert r["max_logit_difference_relative"] <= 2e-6
    assert set(r["times"]) == {"jax_logits", "bridge_logits", "torch_forward", "psmc_jax", "psmc_bridge",
                               "tiny_openvla"}
    meta = {"date": "d", "cpu_count": 2, "machine": "x", "jax": jax.__version__, "devices": [], "command": "c",
            "profile": {"name": "tiny"}, "policy_source": "p"}
    text = perf_report.write_report({"meta": meta, "torch_bridge": r}, tmp_path).read_text()
    assert "## 6. Torch policy bridge (N=8" in text and "one per chunk for all particles" in text


def test_bridge_policy_survives_pickling_for_remote_workers():
    import pickle

    jax_pol = _small_jax_policy(3)
    pol = torch_mlp_policy(jax_pol)
    again = pickle.loads(pickle.dumps(pol))
    obs = jnp.arange(4.0)
    np.testing.assert_array_equal(np.asarray(again.logits(obs)), np.asarray(pol.logits(obs)))
    assert again.device == pol.device and again.dtype == pol.dtype and again.slots == 4


def test_bench_toy_policy_torch_mlp_runs_the_same_episodes_as_jax_mlp(tmp_path, capsys):
    """`python -m bench toy --policy torch-mlp` (untrained head: no training run here) gives the same
    per-step success flags as --policy jax-mlp for the same episodes, and records the backend."""
    import json

    import bench.__main__ as cli

    runs = {}
    for backend in ("jax-mlp", "torch-mlp"):
        out = tmp_path / backend
        argv = ["toy", "--profile", "smoke", "--settings", "unseen_position", "--episodes", "2", "--methods",
                "psmc", "--policy-init", "random", "--policy", backend, "--out", str(out),
                "--no-progress", "--no-plot", "--bootstrap", "50"]
        assert cli.main(argv) == 0
        capsys.readouterr()
        runs[backend] = {p.relative_to(out / "episodes").as_posix(): json.loads(p.read_text())["success"]
                         for p in sorted((out / "episodes").rglob("*.json"))}
        runs[backend + "-config"] = json.loads((out / "config.json").read_text())["policy"]
    assert len(runs["jax-mlp"]) == 2 and runs["jax-mlp"] == runs["torch-mlp"]
    assert runs["torch-mlp-config"]["logits"] == "torch-mlp" and "logits" not in runs["jax-mlp-config"]


# -- observations of any rank (and pytrees of them) -----------------------------------------------

RNG = np.random.default_rng(4)
W_IMAGE = RNG.standard_normal((3, 4, 2, 2, 5)).astype(np.float32)  # obs image [3, 4, 2] -> logits [J=2, B=5]
W_STATE = RNG.standard_normal((7, 2, 5)).astype(np.float32)        # obs state [7]


class ImageHead(torch.nn.Module):
    """logits[n, j, b] = sum_{h,w,c} image[n, h, w, c] W[h, w, c, j, b] (+ arm[n] @ V for a dict
    observation {"arm", "image"}: the vector leaf comes first in the pytree's order); records the shape
    of every image batch it receives."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.from_numpy(W_IMAGE), requires_grad=False)
        self.v = torch.nn.Parameter(torch.from_numpy(W_STATE), requires_grad=False)
        self.shapes = []

    def forward(self, obs):
        image = obs["image"] if isinstance(obs, dict) else obs
        self.shapes.append(tuple(image.shape))
        z = torch.einsum("nhwc,hwcjb->njb", image, self.w)
        return z + torch.einsum("ns,sjb->njb", obs["arm"], self.v) if isinstance(obs, dict) else z


def _reference(image, state=None):
    """The logits of one observation in NumPy, written from the head's definition."""
    z = np.einsum("hwc,hwcjb->jb", image, W_IMAGE)
    return z if state is None else z + np.einsum("s,sjb->jb", state, W_STATE)


def test_observations_of_rank_three_keep_their_layout_and_batch_order():
    """An image observation float[3, 4, 2], alone (eager), under jit(vmap) over 6 and under two nested
    vmaps [2, 3]: the module gets the batch as one tensor [n, 3, 4, 2] (the image not flattened, the
    particles in row-major order) and each particle's logits equal the NumPy reference of its own
    observation (a transposed or mis-flattened image or batch gives other numbers)."""
    head = ImageHead()
    pol = TorchChunkPolicy(head, slots=2, bins=5, decode=lambda t: t)
    images = np.asarray(jax.random.normal(jax.random.key(0), (2, 3, 3, 4, 2)), np.float32)
    np.testing.assert_allclose(np.asarray(pol.logits(jnp.asarray(images[0, 0]))), _reference(images[0, 0]),
                               rtol=1e-5, atol=1e-5)
    flat = jax.jit(jax.vmap(pol.logits))(jnp.asarray(images.reshape(6, 3, 4, 2)))
    nested = jax.jit(jax.vmap(jax.vmap(pol.logits)))(jnp.asarray(images))
    assert head.shapes == [(1, 3, 4, 2), (6, 3, 4, 2), (6, 3, 4, 2)]
    assert flat.shape == (6, 2, 5) and nested.shape == (2, 3, 2, 5)
    for a in range(2):
        for b in range(3):
            ref = _reference(images[a, b])
            np.testing.assert_allclose(np.asarray(nested[a, b]), ref, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(np.asarray(flat[3 * a + b]), ref, rtol=1e-5, atol=1e-5)


def test_a_pytree_observation_of_mixed_ranks_reaches_the_module_leaf_by_leaf():
    """A dict observation {"arm": float[7], "image": float[3, 4, 2]} under vmap over 4: each leaf keeps
    its own rank ([4, 7] and [4, 3, 4, 2]; the rank-1 leaf first, so that a rank taken from the first
    leaf cuts the image's batch wrongly) and the logits equal the NumPy reference."""
    head = ImageHead()
    pol = TorchChunkPolicy(head, slots=2, bins=5, decode=lambda t: t)
    images = np.asarray(jax.random.normal(jax.random.key(1), (4, 3, 4, 2)), np.float32)
    states = np.asarray(jax.random.normal(jax.random.key(2), (4, 7)), np.float32)
    z = jax.jit(jax.vmap(pol.logits))({"arm": jnp.asarray(states), "image": jnp.asarray(images)})
    assert head.shapes == [(4, 3, 4, 2)]
    for i in range(4):
        np.testing.assert_allclose(np.asarray(z[i]), _reference(images[i], states[i]), rtol=1e-5, atol=1e-5)
