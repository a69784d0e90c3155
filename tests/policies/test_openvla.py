"""policies.openvla: OpenVLA(-OFT)'s action tokens and the tiny local stand-in through the torch bridge.

The reference for the token mapping below is a direct NumPy transcription of the ActionTokenizer
conventions (np.digitize against np.linspace(-1, 1, 256), token id = vocab_size - d, decode
bin_centers[clip(vocab_size - id - 1, 0, 254)]), written independently of policies/openvla.py.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import psmc
from policies import openvla as ov

Q01 = np.array([-0.03, -0.05, -0.02, -0.1, -0.2, -0.15, 0.0], np.float32)
Q99 = np.array([0.04, 0.05, 0.03, 0.1, 0.2, 0.25, 1.0], np.float32)
MASK = np.array([True] * 6 + [False])  # openvla oxe/materialize.py: the gripper is not normalised


def _reference_tokens(actions, vocab_size):
    """ActionTokenizer.__call__ on q01/q99-normalised actions: token ids int[..., 7]."""
    norm = np.where(MASK, np.clip(2 * (actions - Q01) / (Q99 - Q01 + 1e-8) - 1, -1, 1), actions)
    return vocab_size - np.digitize(np.clip(norm, -1, 1), np.linspace(-1, 1, 256))


def _reference_actions(token_ids, vocab_size):
    """decode_token_ids_to_actions + _unnormalize_actions (openvla-oft / RLinf)."""
    edges = np.linspace(-1, 1, 256)
    centres = (edges[:-1] + edges[1:]) / 2
    norm = centres[np.clip(vocab_size - token_ids - 1, 0, centres.shape[0] - 1)]
    return np.where(MASK, 0.5 * (norm + 1) * (Q99 - Q01 + 1e-8) + Q01, norm)


def test_action_tokens_are_the_last_256_ids_and_round_trip_to_the_bin_centre():
    rng = np.random.default_rng(0)
    span = Q99 - Q01
    actions = rng.uniform(Q01 - 0.1 * span, Q99 + 0.1 * span, size=(500, 8, 7)).astype(np.float32)
    actions[:, :, 6] = rng.uniform(0.0, 1.0, size=(500, 8))  # the gripper lives in [0, 1]
    actions[0, 0] = Q99  # the +1 edge: digitize gives 256, the clip maps it to the last centre
    actions[0, 1] = Q01
    dec = ov.make_decoder(Q01, Q99, MASK)
    bins = np.asarray(dec.encode(actions))  # int32[500, 56]
    ids = np.asarray(ov.bins_to_token_ids(bins))
    assert bins.shape == (500, 56) and bins.min() >= 0 and bins.max() <= 255
    assert ids.min() >= 32000 - 256 and ids.max() <= 31999  # 31744 = ACTION_TOKEN_BEGIN_IDX (31743) + 1
    np.testing.assert_array_equal(ids.reshape(500, 8, 7), _reference_tokens(actions, 32000))
    back = np.asarray(jax.vmap(dec)(jnp.asarray(bins)))  # float[500, 8, 7]
    np.testing.assert_allclose(back, _reference_actions(ids.reshape(500, 8, 7), 32000), atol=1e-6)
    # the decoded value is the centre of the bin holding the (clipped) action: within half a bin
    clipped = np.where(MASK, np.clip(actions, Q01, Q99), actions)
    half_bin = np.where(MASK, (2 / 255) / 2 * span / 2, 1 / 255)
    assert np.all(np.abs(back - clipped) <= half_bin + 1e-6)
    # a decoded action encodes to the same bin, except bin 0 (only an action on the +1 edge): it
    # shares the last centre with bin 1, whose interval holds that centre
    assert (bins == 0).any()
    np.testing.assert_array_equal(np.asarray(dec.encode(back)), np.where(bins == 0, 1, bins))


def test_bin_order_and_extremes_follow_openvla():
    centres = ov.bin_centres()
    assert centres.shape == (255,) and np.isclose(centres[0], -1 + 1 / 255)
    v = np.asarray(ov.bins_to_normalised(jnp.array([0, 1, 2, 254, 255])))
    # bin b is token id vocab_size - 256 + b, d = 256 - b: bins 0 and 1 share the last centre
    np.testing.assert_allclose(v, [centres[254], centres[254], centres[253], centres[1], centres[0]], rtol=1e-6)
    assert int(ov.bins_to_token_ids(0)) == 31744 and int(ov.token_ids_to_bins(31999)) == 255
    assert int(ov.normalised_to_bins(1.0)) == 0 and int(ov.normalised_to_bins(-1.0)) == 255


def test_gripper_binary_mapping_of_rlinf_maniskill_and_norm_stats():
    stats = {"bridge_orig": {"action": {"q01": Q01.tolist(), "q99": Q99.tolist(), "mask": MASK.tolist()}}}
    raw = ov.OpenVLAActionDecoder.from_norm_stats(stats, "bridge_orig")
    binary = ov.OpenVLAActionDecoder.from_norm_stats(stats, "bridge_orig", gripper="binary")
    tokens = jax.random.randint(jax.random.key(0), (56,), 0, 256)
    a, b = np.asarray(raw(tokens)), np.asarray(binary(tokens))
    np.testing.assert_array_equal(a[:, :6], b[:, :6])
    np.testing.assert_array_equal(b[:, 6], np.where(a[:, 6] > 0.5, 1.0, -1.0))
    assert set(np.unique(b[:, 6])) <= {-1.0, 1.0} and a.shape == (8, 7)
    with pytest.raises(ValueError, match="unnorm_key"):
        ov.OpenVLAActionDecoder.from_norm_stats(stats, "libero_10")
    with pytest.raises(ValueError, match="^gripper:"):
        ov.make_decoder(Q01, Q99, MASK, gripper="open")
    with pytest.raises(ValueError, match="^q99:"):
        ov.make_decoder(Q01, Q99[:6], MASK)


def test_action_logits_reads_the_position_before_each_action_token_and_the_action_ids():
    n, seq, vocab, padded = 2, 80, 512, 576
    lm = torch.arange(n * seq * padded, dtype=torch.float32).reshape(n, seq, padded)
    first = 20  # index of the first action placeholder
    z = ov.action_logits(lm, first_action_position=first, vocab_size=vocab)
    assert tuple(z.shape) == (n, 56, 256)
    np.testing.assert_array_equal(z.numpy(), lm[:, first - 1:first - 1 + 56, vocab - 256:vocab].numpy())
    # RLinf masks every id outside [vocab - 256, vocab) with -inf before the softmax: same distribution
    rlinf = lm[:, first - 1:first - 1 + 56].clone() / 1000.0
    rlinf[..., :vocab - 256] = -torch.inf
    rlinf[..., vocab:] = -torch.inf
    np.testing.assert_allclose(torch.softmax(rlinf, -1)[..., vocab - 256:vocab].numpy(),
                               torch.softmax(z / 1000.0, -1).numpy(), rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="first_action_position"):
        ov.action_logits(lm, first_action_position=30, vocab_size=vocab)  # 29 + 56 > 80


@pytest.mark.parametrize("bidirectional", [True, False])
def test_tiny_openvla_reads_the_rows_before_the_last_56_positions_of_its_sequence(bidirectional):
    """The sequence the tiny model feeds its language model ends with the 56 action placeholders
    ([<BOS>] + patches + prompt + 56 actions, whatever the sizes), and token t + 1 is predicted at row
    t: so the policy's logits must be the LM output rows S - 57 .. S - 2 (S: the sequence length seen
    by the LM, captured by a forward hook) at the last 256 text ids. Counted from the captured output,
    not from the module's first_action_position."""
    model = ov.tiny_openvla(14, num_patches=3, prompt_len=5, seed=4, bidirectional=bidirectional)
    seen = []
    handle = model.language_model.register_forward_hook(lambda mod, args, out: seen.append(out.logits.detach()))
    try:
        obs = torch.linspace(-1.0, 1.0, 2 * 14).reshape(2, 14)
        with torch.inference_mode():
            z = model(obs)
    finally:
        handle.remove()
    (full,) = seen
    s = full.shape[1]
    assert s == 1 + 3 + 5 + 56
    np.testing.assert_array_equal(z.numpy(), full[:, s - 57:s - 1, model.vocab_size - 256:model.vocab_size].numpy())


class ReachWorld(NamedTuple):
    """float[7] state; one chunk adds 0.05 x the 8 actions; obs = (state, target - state)."""

    target: jax.Array

    def observe(self, state):
        return jnp.concatenate([state, self.target - state])

    def step(self, state, actions, key):
        traj = state + 0.05 * jnp.cumsum(actions, 0)
        return traj[-1], {"success": jnp.linalg.norm(traj - self.target, axis=-1) < 0.1}


def test_tiny_openvla_one_lm_forward_per_chunk_under_power_smc():
    pol = ov.tiny_openvla_policy(14, q01=Q01, q99=Q99, mask=MASK, gripper="binary")
    model = pol.forward
    assert model.language_model.config.vocab_size == 576 and model.vocab_size == 512
    world = ReachWorld(jnp.full(7, 0.3))
    s0 = jnp.zeros(7)
    z = pol.logits(world.observe(s0))
    assert z.shape == (56, 256) and z.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(z)))
    cfg = psmc.PowerSMCConfig(num_particles=8, horizon=3, alpha=2.5, ramp_chunks=2, resample_every=2)
    before = model.lm_forward_calls
    out = jax.jit(psmc.power_smc)(jax.random.key(0), pol, world, s0, cfg)
    jax.block_until_ready(out)
    assert model.lm_forward_calls - before == cfg.horizon  # 56 tokens x 8 particles: one LM forward a chunk
    plan = psmc.select_plan(jax.random.key(1), out)
    actions = np.asarray(jax.vmap(pol.decode)(plan))  # float[P, 8, 7]
    assert actions.shape == (3, 8, 7) and not bool(out.degenerate)
    assert np.all(actions[..., :6] >= Q01[:6] - 1e-6) and np.all(actions[..., :6] <= Q99[:6] + 1e-6)
    assert set(np.unique(actions[..., 6])) <= {-1.0, 1.0}


def test_tiny_openvla_attention_modes_and_bfloat16():
    obs = jax.random.normal(jax.random.key(2), (4, 14))
    bi = ov.tiny_openvla_policy(14, seed=3)
    causal = ov.tiny_openvla_policy(14, seed=3, bidirectional=False)
    bf16 = ov.tiny_openvla_policy(14, seed=3, dtype=torch.bfloat16)
    z_bi, z_causal = jax.vmap(bi.logits)(obs), jax.vmap(causal.logits)(obs)
    assert not np.allclose(z_bi, z_causal)  # the full mask reaches the model (OFT's bidirectional attention)
    z_bf16 = jax.jit(jax.vmap(bf16.logits))(obs)
    assert bf16.dtype == torch.bfloat16 and z_bf16.dtype == jnp.float32
    # bfloat16 (eps 2^-8) through 2 layers: 5% of the logit scale
    assert float(jnp.max(jnp.abs(z_bf16 - z_bi))) <= 0.05 * float(jnp.max(jnp.abs(z_bi)))
    with pytest.raises(ValueError, match="^vocab_size:"):
        ov.tiny_openvla(14, vocab_size=300)
    with pytest.raises(ValueError, match="^layers:"):
        ov.tiny_openvla(14, layers=0)


@pytest.mark.gpu
def test_real_checkpoint():
    """An OpenVLA-OFT checkpoint from OPENVLA_OFT_CHECKPOINT (a local folder) on a CUDA GPU; never run here."""
    path = os.environ.get("OPENVLA_OFT_CHECKPOINT")
    if not path or not torch.cuda.is_available():
        pytest.skip("needs OPENVLA_OFT_CHECKPOINT (a local OpenVLA-OFT folder) and a CUDA GPU")
    pol = ov.load_openvla_oft(path, unnorm_key=os.environ.get("OPENVLA_OFT_UNNORM_KEY", "bridge_orig"),
                              instruction="put the carrot on the plate")
    image = jnp.zeros((224, 224, 3), jnp.uint8)
    z = jax.jit(jax.vmap(pol.logits))(jnp.stack([image, image]))
    assert z.shape == (2, 56, 256) and bool(jnp.all(jnp.isfinite(z)))
    assert pol.decode(psmc.sample_chunk(jax.random.key(0), pol, image, 0.6)).shape == (8, 7)


def test_command_line_plugs_the_tiny_policy_in_and_refuses_a_missing_checkpoint(capsys, tmp_path):
    assert ov.main(["--policy", "tiny", "--particles", "4"]) == 0
    out = capsys.readouterr().out
    assert "logits (4, 56, 256)" in out and "one forward of batch 4" in out and "actions (8, 7)" in out
    oft, png = ["--policy", "openvla-oft", "--checkpoint"], str(tmp_path / "x.png")
    for argv, message in (([*oft, str(tmp_path / "missing")], "--checkpoint"),
                          ([*oft, str(tmp_path), "--image", png], "--image: no such file"),  # before the checkpoint loads
                          (["--policy", "tiny", "--image", png], "--image: only with --policy openvla-oft"),
                          (["--policy", "tiny", "--checkpoint", str(tmp_path)], "--checkpoint: only with"),
                          (["--policy", "tiny", "--particles", "0"], "argument --particles: must be >= 1, got 0")):
        with pytest.raises(SystemExit) as err:
            ov.main(argv)
        assert err.value.code == 2 and message in capsys.readouterr().err


def test_tiny_policy_survives_pickling_for_remote_workers():
    """Ray executors ship the policy to worker processes by pickle: the bridge, its static module and
    the decoder must round-trip (the module class is built lazily but found as policies.openvla.TinyOpenVLA)."""
    import pickle

    pol = ov.tiny_openvla_policy(14, seed=1)
    again = pickle.loads(pickle.dumps(pol))
    obs = jnp.linspace(-1.0, 1.0, 14)
    np.testing.assert_array_equal(np.asarray(again.logits(obs)), np.asarray(pol.logits(obs)))
    np.testing.assert_array_equal(np.asarray(again.decode(jnp.arange(56))), np.asarray(pol.decode(jnp.arange(56))))
