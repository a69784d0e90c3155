"""The OpenVLA / OpenVLA-OFT action interface as the RLinf evaluation uses it, and a small local stand-in.

One chunk is K = 8 steps x d_act = 7 dimensions = J = 56 action tokens (paper.md A.3: "the quantized
OpenVLA-OFT head"), predicted in parallel by ONE forward pass of the language model; each token is one
of the last 256 ids of the (un-padded) vocabulary. ``action_logits`` reads the causal-LM output at
the action positions and returns ``logits[n, 56, 256]``; ``OpenVLAActionDecoder`` maps tokens
``int32[56]`` back to ``actions[8, 7]``. ``TinyOpenVLA`` is a tiny randomly initialised transformers
Llama behind a linear projector of the observation (built locally, nothing is downloaded), wired
through both; ``load_openvla_oft`` is the same wiring for a real checkpoint (GPU path, never run here).

Conventions, read in the public sources (openvla/openvla at c8f03f4, moojink/openvla-oft at 213c5ff,
RLinf/RLinf at a3816b5); the code below is written from them, not copied:

* Bins (openvla ``prismatic/vla/action_tokenizer.py``, ``ActionTokenizer``; the same lines in
  ``prismatic/extern/hf/modeling_prismatic.py``, ``OpenVLAForActionPrediction.__init__``, of both
  repositories and in RLinf's ``setup_config_and_processor``): ``bins = np.linspace(-1, 1, 256)`` are
  256 EDGES, ``bin_centers = (bins[:-1] + bins[1:]) / 2`` the 255 centres between them.
* Token ids: ``vocab_size = text_config.vocab_size - pad_to_multiple_of`` (32064 - 64 = 32000 for the
  Llama 2 backbone). A normalised action a in [-1, 1] is encoded as ``d = np.digitize(a, bins)`` in
  [1, 256] and ``token_id = vocab_size - d``; decoding is
  ``bin_centers[clip(vocab_size - token_id - 1, 0, 254)]``. So the action ids are
  [vocab_size - 256, vocab_size) (31744 .. 31999; openvla-oft ``prismatic/vla/constants.py``:
  ``ACTION_TOKEN_BEGIN_IDX = 31743``, action tokens are those above it) and the two ids
  vocab_size - 256 and vocab_size - 255 both decode to the last centre (256 logits, 255 values).
  Here bin b in [0, 256) of ``logits[:, j, b]`` is token id ``vocab_size - 256 + b`` (vocabulary
  order), i.e. d = 256 - b: a higher bin is a LOWER action value.
* Un-normalisation (openvla-oft ``modeling_prismatic.py``, ``_unnormalize_actions``; RLinf
  ``openvla_oft_action_model.py``, ``_unnormalize_actions``; BOUNDS_Q99 for LIBERO and bridge, constants.py):
  ``where(mask, 0.5 * (a + 1) * (q99 - q01 + 1e-8) + q01, a)`` with q01 / q99 / mask from the
  checkpoint's ``norm_stats[unnorm_key]["action"]`` (openvla's own ``predict_action`` omits the 1e-8).
  The mask is ``[True] * 6 + [False]`` for end-effector actions (openvla
  ``prismatic/vla/datasets/rlds/oxe/materialize.py``): the gripper is NOT un-normalised; its value is
  the bin centre itself (the datasets store it in [0, 1], 1 = open). The training-side normalisation
  is ``clip(2 (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1)`` where the mask is set
  (openvla ``prismatic/vla/datasets/rlds/utils/data_utils.py``).
* The gripper in RLinf's ManiSkill evaluation (``rlinf/envs/action_utils.py``,
  ``prepare_actions_for_maniskill``, policy setup ``widowx_bridge`` in
  ``evaluations/maniskill/maniskill_ood_openvlaoft_eval.yaml``): ``gripper = 2 * (open > 0.5) - 1``,
  the other six dimensions times ``action_scale`` = 1. ``OpenVLAActionDecoder(gripper="binary")``
  applies that mapping; ``gripper="raw"`` returns what the model's ``predict_action`` returns.
* Parallel decoding (openvla-oft ``modeling_prismatic.py``, ``predict_action`` /
  ``_regression_or_discrete_prediction``; RLinf ``predict_action_batch``): the prompt gets 56
  placeholder tokens (and a stop token, which RLinf drops again before the forward), the input
  embeddings of the action positions are zeroed, the vision patches are inserted after <BOS>, and
  ONE forward of the language model (bidirectional attention in the OFT fork of transformers,
  openvla-oft ``pyproject.toml``) gives the logits. The logits of the action tokens are read at
  positions ``n_patches + n_prompt_tokens`` .. ``+ 56`` (the position BEFORE each action token:
  the next-token convention), and RLinf sets every vocabulary entry outside
  [vocab_size - 256, vocab_size) to -inf before temperature, top-k and sampling, i.e. the softmax is
  over the 256 action ids only; that is exactly the slice ``action_logits`` returns. Slot order:
  RLinf reshapes the 56 tokens to [-1, action_dim], so slot j = k * 7 + i (step k, dimension i), the
  order of psmc's slots.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import psmc
from policies.validate import positive_int

ACTION_DIM = 7          # openvla-oft constants.py (LIBERO, bridge); RLinf model/openvla_oft.yaml action_dim
CHUNK_LEN = 8           # NUM_ACTIONS_CHUNK (LIBERO); RLinf num_action_chunks; paper.md Table A1 K
NUM_BINS = 256          # n_action_bins
NUM_ACTION_TOKENS = ACTION_DIM * CHUNK_LEN  # 56
OPENVLA_VOCAB_SIZE = 32000  # Llama 2: text_config.vocab_size 32064 - pad_to_multiple_of 64
GRIPPER_MODES = ("raw", "binary")


# ---------------------------------------------------------------- the token mapping (JAX)

def bin_edges(num_bins: int = NUM_BINS) -> np.ndarray:
    """float[num_bins] edges ``np.linspace(-1, 1, num_bins)`` (OpenVLA's ``bins``)."""
    return np.linspace(-1.0, 1.0, num_bins)


def bin_centres(num_bins: int = NUM_BINS) -> np.ndarray:
    """float[num_bins - 1] centres between the edges (OpenVLA's ``bin_centers``)."""
    e = bin_edges(num_bins)
    return (e[:-1] + e[1:]) / 2.0


def bins_to_token_ids(bins, vocab_size: int = OPENVLA_VOCAB_SIZE, num_bins: int = NUM_BINS):
    """Token ids of slot bins b in [0, num_bins): the last ``num_bins`` ids of the vocabulary, in order."""
    return jnp.asarray(bins, jnp.int32) + (vocab_size - num_bins)


def token_ids_to_bins(token_ids, vocab_size: int = OPENVLA_VOCAB_SIZE, num_bins: int = NUM_BINS):
    """Inverse of :func:`bins_to_token_ids`."""
    return jnp.asarray(token_ids, jnp.int32) - (vocab_size - num_bins)


def bins_to_normalised(bins, num_bins: int = NUM_BINS) -> jax.Array:
    """Normalised actions in [-1, 1] of slot bins: ``bin_centers[clip(num_bins - b - 1, 0, num_bins - 2)]``
    (``vocab_size - token_id - 1`` with token_id = vocab_size - num_bins + b)."""
    centres = jnp.asarray(bin_centres(num_bins), jnp.float32)
    idx = jnp.clip(num_bins - jnp.asarray(bins, jnp.int32) - 1, 0, num_bins - 2)
    return centres[idx]


def normalised_to_bins(values, num_bins: int = NUM_BINS) -> jax.Array:
    """Slot bins of normalised actions: ``num_bins - digitize(clip(v, -1, 1), edges)`` (ActionTokenizer)."""
    v = jnp.clip(jnp.asarray(values, jnp.float32), -1.0, 1.0)
    d = jnp.digitize(v, jnp.asarray(bin_edges(num_bins), jnp.float32))  # in [1, num_bins]
    return (num_bins - d).astype(jnp.int32)


def unnormalise(values, q01, q99, mask) -> jax.Array:
    """BOUNDS_Q99 un-normalisation ``where(mask, 0.5 (v + 1)(q99 - q01 + 1e-8) + q01, v)`` per dimension."""
    v = jnp.asarray(values, jnp.float32)
    return jnp.where(mask, 0.5 * (v + 1.0) * (q99 - q01 + 1e-8) + q01, v)


def normalise(actions, q01, q99, mask) -> jax.Array:
    """The training-side normalisation ``where(mask, clip(2 (a - q01) / (q99 - q01 + 1e-8) - 1, -1, 1), a)``."""
    a = jnp.asarray(actions, jnp.float32)
    return jnp.where(mask, jnp.clip(2.0 * (a - q01) / (q99 - q01 + 1e-8) - 1.0, -1.0, 1.0), a)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["q01", "q99", "mask"],
                   meta_fields=["chunk_len", "action_dim", "num_bins", "gripper"])
@dataclasses.dataclass(frozen=True)
class OpenVLAActionDecoder:
    """decode(tokens int32[K * d]) -> actions float[K, d] of the OpenVLA(-OFT) action head.

    q01, q99: float[d] (norm_stats[unnorm_key]["action"]); mask: bool[d] (True: un-normalise; the
    gripper is False in OpenVLA's statistics). Array leaves are traced: new statistics never recompile.
    gripper: "raw" (the model's value, as ``predict_action`` returns it) or "binary" (RLinf's ManiSkill
    mapping ``2 * (x > 0.5) - 1`` of the last dimension). Build it with :func:`make_decoder` or
    :meth:`from_norm_stats` (those validate).
    """

    q01: jax.Array
    q99: jax.Array
    mask: jax.Array
    chunk_len: int = CHUNK_LEN
    action_dim: int = ACTION_DIM
    num_bins: int = NUM_BINS
    gripper: str = "raw"

    def __call__(self, tokens) -> jax.Array:
        tokens = jnp.asarray(tokens)
        if tokens.shape != (self.chunk_len * self.action_dim,):
            raise ValueError(f"tokens: expected shape ({self.chunk_len * self.action_dim},), got {tokens.shape}")
        v = bins_to_normalised(tokens, self.num_bins).reshape(self.chunk_len, self.action_dim)
        a = unnormalise(v, self.q01, self.q99, self.mask)
        if self.gripper == "binary":
            a = a.at[:, -1].set(jnp.where(a[:, -1] > 0.5, 1.0, -1.0))
        return a

    def encode(self, actions) -> jax.Array:
        """int32[..., K * d] slot bins of actions float[..., K, d] (before any gripper mapping)."""
        bins = normalised_to_bins(normalise(actions, self.q01, self.q99, self.mask), self.num_bins)
        return bins.reshape(*bins.shape[:-2], -1)

    @classmethod
    def from_norm_stats(cls, norm_stats: Mapping, unnorm_key: str, **kwargs) -> "OpenVLAActionDecoder":
        """From a checkpoint's ``norm_stats`` (config.json): ``norm_stats[unnorm_key]["action"]``."""
        if unnorm_key not in norm_stats:
            raise ValueError(f"unnorm_key: {unnorm_key!r} is not in norm_stats (have {sorted(norm_stats)})")
        stats = norm_stats[unnorm_key]["action"]
        return make_decoder(stats["q01"], stats["q99"], stats.get("mask"), **kwargs)


def make_decoder(q01: Sequence[float], q99: Sequence[float], mask: Sequence[bool] | None = None, *,
                 chunk_len: int = CHUNK_LEN, gripper: str = "raw", num_bins: int = NUM_BINS) -> OpenVLAActionDecoder:
    """A validated :class:`OpenVLAActionDecoder`; ``mask=None`` un-normalises every dimension (OpenVLA's
    default when the statistics carry no mask)."""
    q01 = np.asarray(q01, np.float32).reshape(-1)
    q99 = np.asarray(q99, np.float32).reshape(-1)
    d = q01.shape[0]
    if q99.shape != (d,):
        raise ValueError(f"q99: expected {d} values like q01, got shape {q99.shape}")
    mask = np.ones(d, bool) if mask is None else np.asarray(mask, bool).reshape(-1)
    if mask.shape != (d,):
        raise ValueError(f"mask: expected {d} flags like q01, got shape {mask.shape}")
    if np.any(q99[mask] < q01[mask]):
        raise ValueError("q99: must be >= q01 in every un-normalised dimension")
    if gripper not in GRIPPER_MODES:
        raise ValueError(f"gripper: expected one of {GRIPPER_MODES}, got {gripper!r}")
    if not isinstance(chunk_len, int) or chunk_len < 1:
        raise ValueError(f"chunk_len: expected a positive int, got {chunk_len!r}")
    return OpenVLAActionDecoder(jnp.asarray(q01), jnp.asarray(q99), jnp.asarray(mask), chunk_len=chunk_len,
                                action_dim=d, num_bins=int(num_bins), gripper=gripper)


# ---------------------------------------------------------------- reading the LM output (torch)

def action_logits(lm_logits, *, first_action_position: int, vocab_size: int,
                  num_tokens: int = NUM_ACTION_TOKENS, num_bins: int = NUM_BINS):
    """logits[n, num_tokens, num_bins] of the action tokens from a causal-LM output [n, S, V_padded].

    ``first_action_position``: the sequence index of the first action placeholder (RLinf:
    ``n_patches + n_prompt_tokens + 1``, <BOS> at 0). Position t's logits predict token t + 1, so the
    action logits are rows ``first_action_position - 1 ..`` ``+ num_tokens``; columns are the action
    ids [vocab_size - num_bins, vocab_size) (RLinf masks every other column with -inf, which leaves
    the same softmax). A view, no copy.
    """
    start = int(first_action_position) - 1
    if start < 0 or start + num_tokens > lm_logits.shape[1]:
        raise ValueError(f"first_action_position: {first_action_position} leaves no room for {num_tokens} action "
                         f"positions in a sequence of {lm_logits.shape[1]}")
    if vocab_size > lm_logits.shape[2] or vocab_size < num_bins:
        raise ValueError(f"vocab_size: {vocab_size} does not fit logits over {lm_logits.shape[2]} entries")
    return lm_logits[:, start:start + num_tokens, vocab_size - num_bins:vocab_size]


# ---------------------------------------------------------------- a tiny local stand-in (torch)

def _torch():
    import torch  # torch and transformers are the `torch` extra; importing this module never needs them

    return torch


def tiny_openvla(obs_dim: int, *, num_patches: int = 4, prompt_len: int = 8, hidden: int = 64,
                 layers: int = 2, heads: int = 4, vocab_size: int = 512, pad_to_multiple_of: int = 64,
                 bidirectional: bool = True, seed: int = 0):
    """A :class:`TinyOpenVLA` (see there): a few-layer Llama, random weights from ``seed``, no download."""
    return make_tiny_openvla_class()(obs_dim, num_patches=num_patches, prompt_len=prompt_len, hidden=hidden,
                                     layers=layers, heads=heads, vocab_size=vocab_size,
                                     pad_to_multiple_of=pad_to_multiple_of, bidirectional=bidirectional, seed=seed)


@functools.lru_cache(maxsize=None)
def make_tiny_openvla_class():
    """The ``TinyOpenVLA`` module class, defined at first use so that ``import policies.openvla`` needs
    neither torch nor transformers (the JAX token mapping works without them)."""
    torch = _torch()
    from transformers import LlamaConfig, LlamaForCausalLM

    class TinyOpenVLA(torch.nn.Module):
        """OpenVLA-OFT's discrete action path in miniature: obs float[n, obs_dim] -> logits float[n, 56, 256].

        A linear projector maps the observation to ``num_patches`` prompt embeddings (the role of
        OpenVLA's vision backbone + projector); the sequence is
        [<BOS>] + patches + ``prompt_len`` fixed instruction ids (the last one plays Llama's 29871
        "space") + 56 action placeholders with zeroed embeddings, and ONE forward of a randomly
        initialised ``transformers`` Llama (``layers`` layers, text vocabulary ``vocab_size`` +
        ``pad_to_multiple_of`` padding ids, as OpenVLA pads 32000 to 32064) gives every action
        token's logits at once, read by :func:`action_logits`. ``bidirectional`` attention (a full
        4D mask) is what the OFT fork of transformers does; ``False`` keeps Llama's causal mask.
        ``lm_forward_calls`` counts the language-model forwards (parallel decoding: one per batch).
        """

        def __init__(self, obs_dim, *, num_patches, prompt_len, hidden, layers, heads, vocab_size,
                     pad_to_multiple_of, bidirectional, seed):
            super().__init__()
            for name, v in (("obs_dim", obs_dim), ("num_patches", num_patches), ("prompt_len", prompt_len),
                            ("hidden", hidden), ("layers", layers), ("heads", heads)):
                if not isinstance(v, int) or v < 1:
                    raise ValueError(f"{name}: expected a positive int, got {v!r}")
            if vocab_size < 2 * NUM_BINS:
                raise ValueError(f"vocab_size: expected >= {2 * NUM_BINS} (256 action ids + the text ids), got {vocab_size}")
            self.obs_dim, self.num_patches, self.hidden = obs_dim, num_patches, hidden
            self.vocab_size, self.bidirectional = vocab_size, bool(bidirectional)
            config = LlamaConfig(vocab_size=vocab_size + pad_to_multiple_of, hidden_size=hidden,
                                 intermediate_size=2 * hidden, num_hidden_layers=layers, num_attention_heads=heads,
                                 num_key_value_heads=heads, max_position_embeddings=256, bos_token_id=1,
                                 eos_token_id=2, pad_token_id=0, tie_word_embeddings=False)
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                self.projector = torch.nn.Linear(obs_dim, num_patches * hidden)
                self.language_model = LlamaForCausalLM(config)
                # a fixed "instruction": ids among the text tokens (below the action ids), BOS first
                text_ids = torch.randint(3, vocab_size - NUM_BINS, (prompt_len,))
            self.register_buffer("prompt_ids", torch.cat([torch.tensor([1]), text_ids]), persistent=False)
            self.first_action_position = 1 + num_patches + prompt_len  # <BOS> + patches + prompt
            self.lm_forward_calls = 0
            self.eval()

        def forward(self, obs):
            n = obs.shape[0]
            emb = self.language_model.get_input_embeddings()
            prompt = emb(self.prompt_ids).unsqueeze(0).expand(n, -1, -1)          # [n, 1 + prompt_len, H]
            patches = self.projector(obs).reshape(n, self.num_patches, self.hidden)
            actions = torch.zeros(n, NUM_ACTION_TOKENS, self.hidden, dtype=prompt.dtype, device=prompt.device)
            seq = torch.cat([prompt[:, :1], patches.to(prompt.dtype), prompt[:, 1:], actions], dim=1)
            mask = None
            if self.bidirectional:
                mask = torch.zeros(n, 1, seq.shape[1], seq.shape[1], dtype=seq.dtype, device=seq.device)
            self.lm_forward_calls += 1
            out = self.language_model(inputs_embeds=seq, attention_mask=mask, use_cache=False)
            return action_logits(out.logits, first_action_position=self.first_action_position,
                                 vocab_size=self.vocab_size)

    TinyOpenVLA.__qualname__ = "TinyOpenVLA"  # pickle finds it as policies.openvla.TinyOpenVLA (__getattr__)
    return TinyOpenVLA


def __getattr__(name: str):
    if name == "TinyOpenVLA":  # the class, built at first use (torch and transformers are imported then)
        return make_tiny_openvla_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def tiny_openvla_policy(obs_dim: int, *, q01=None, q99=None, mask=None, gripper: str = "raw",
                        dtype=None, **model_kwargs):
    """The tiny stand-in behind ``policies.torch_bridge.TorchChunkPolicy``: a ChunkPolicy with
    logits float[56, 256] and decode -> float[8, 7] (bounds default to [-1, 1], gripper unmasked
    as in OpenVLA's statistics)."""
    from policies.torch_bridge import TorchChunkPolicy

    model = tiny_openvla(obs_dim, **model_kwargs)
    if dtype is not None:
        model = model.to(dtype)
    q01 = -np.ones(ACTION_DIM) if q01 is None else q01
    q99 = np.ones(ACTION_DIM) if q99 is None else q99
    mask = [True] * (ACTION_DIM - 1) + [False] if mask is None else mask
    return TorchChunkPolicy(model, slots=NUM_ACTION_TOKENS, bins=NUM_BINS,
                            decode=make_decoder(q01, q99, mask, gripper=gripper))


# ---------------------------------------------------------------- a real checkpoint (GPU path, not run here)

def load_openvla_oft(checkpoint: str, *, unnorm_key: str, instruction: str, device: str = "cuda",
                     dtype: Any = None, gripper: str = "binary"):
    """An OpenVLA-OFT checkpoint on disk behind the torch bridge. WRITTEN, NEVER RUN HERE (no GPU,
    no 7B weights on this machine; ``tests/policies/test_openvla.py::test_real_checkpoint`` is marked ``gpu``).

    checkpoint: a local folder with the Hugging Face files (config.json with ``norm_stats``, the
        weights, the ``modeling_prismatic.py`` remote code); ``local_files_only``: nothing is downloaded.
    instruction: the task text (fixed per policy object: a new instruction is a new policy).
    Observation: uint8[224, 224, 3] RGB (a batch under vmap). The forward follows openvla-oft's
    ``predict_action`` discrete path with the checkpoint's own methods and returns ``action_logits``.
    """
    torch = _torch()
    from transformers import AutoModelForVision2Seq, AutoProcessor

    from policies.torch_bridge import TorchChunkPolicy

    dtype = torch.bfloat16 if dtype is None else dtype
    processor = AutoProcessor.from_pretrained(checkpoint, trust_remote_code=True, local_files_only=True)
    vla = AutoModelForVision2Seq.from_pretrained(checkpoint, trust_remote_code=True, local_files_only=True,
                                                 torch_dtype=dtype).to(device).eval()
    prompt = f"In: What action should the robot take to {instruction.lower()}?\nOut:"

    class OpenVLAOFTForward(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.vla = vla

        def forward(self, images):
            from PIL import Image

            pil = [Image.fromarray(im.to(torch.uint8).cpu().numpy()) for im in images]
            inputs = processor([prompt] * len(pil), pil, return_tensors="pt").to(device)
            ids, att = inputs["input_ids"], inputs["attention_mask"]
            if not bool(torch.all(ids[:, -1] == 29871)):  # the empty token after "Out:" (predict_action)
                ids = torch.cat([ids, torch.full_like(ids[:, :1], 29871)], dim=1)
                att = torch.cat([att, torch.ones_like(att[:, :1])], dim=1)
            n_prompt = ids.shape[1] - 1  # without <BOS>
            labels = torch.full_like(ids, -100)
            ids, att = self.vla._prepare_input_for_action_prediction(ids, att)
            labels = self.vla._prepare_labels_for_action_prediction(labels, ids)
            emb = self.vla.get_input_embeddings()(ids)
            actions_mask = self.vla._process_action_masks(labels)
            patches = self.vla._process_vision_features(inputs["pixel_values"].to(dtype), None, use_film=False)
            emb = emb * ~actions_mask.unsqueeze(-1)
            mm, mm_att = self.vla._build_multimodal_attention(emb, patches, att)
            out = self.vla.language_model(inputs_embeds=mm, attention_mask=mm_att, use_cache=False)
            return action_logits(out.logits, first_action_position=patches.shape[1] + n_prompt + 1,
                                 vocab_size=self.vla.vocab_size)

    decoder = OpenVLAActionDecoder.from_norm_stats(vla.norm_stats, unnorm_key, gripper=gripper)
    return TorchChunkPolicy(OpenVLAOFTForward(), slots=NUM_ACTION_TOKENS, bins=NUM_BINS, decode=decoder,
                            device=device, dtype=dtype)


# ---------------------------------------------------------------- command line: does a policy plug in?

def main(argv: Sequence[str] | None = None) -> int:
    """``python -m policies.openvla --policy tiny|openvla-oft [--checkpoint PATH]``: build the policy behind
    the torch bridge, run ONE forward for --particles copies of an observation (as one Power-SMC chunk
    does), sample a chunk at temperature 0.6 and print the decoded actions[8, 7] and the forward's time."""
    parser = argparse.ArgumentParser(prog="python -m policies.openvla", description=main.__doc__)
    parser.add_argument("--policy", choices=("tiny", "openvla-oft"), default="tiny",
                        help="tiny: the local random stand-in (runs anywhere); openvla-oft: a checkpoint folder "
                             "(GPU path, not run on the project's CPU machine)")
    parser.add_argument("--checkpoint", metavar="PATH", help="with --policy openvla-oft: the local Hugging Face folder")
    parser.add_argument("--unnorm-key", default="bridge_orig", help="norm_stats key (default bridge_orig, RLinf ManiSkill)")
    parser.add_argument("--instruction", default="put the carrot on the plate")
    parser.add_argument("--image", metavar="PNG", help="with openvla-oft: the observation image (default: mid-grey)")
    parser.add_argument("--particles", type=positive_int(), default=64, help="batch of one forward (default 64 = Table A1 N)")
    parser.add_argument("--device", default=None, help="torch device (default: cuda for openvla-oft, cpu for tiny)")
    args = parser.parse_args(argv)
    if args.policy == "tiny":  # the stand-in reads neither: say so rather than ignore them
        for option, value in (("--checkpoint", args.checkpoint), ("--image", args.image)):
            if value is not None:
                parser.error(f"{option}: only with --policy openvla-oft")
    if args.image is not None and not os.path.isfile(args.image):  # before a checkpoint of gigabytes is loaded
        parser.error(f"--image: no such file {args.image!r}")
    if args.policy == "openvla-oft":
        if not args.checkpoint or not os.path.isdir(args.checkpoint):
            parser.error(f"--checkpoint: --policy openvla-oft needs a local checkpoint folder, got {args.checkpoint!r}")
        policy = load_openvla_oft(args.checkpoint, unnorm_key=args.unnorm_key, instruction=args.instruction,
                                  device=args.device or "cuda")
        if args.image:
            from PIL import Image

            obs = jnp.asarray(np.asarray(Image.open(args.image).convert("RGB").resize((224, 224))), jnp.uint8)
        else:
            obs = jnp.full((224, 224, 3), 128, jnp.uint8)
    else:
        policy = tiny_openvla_policy(14, gripper="binary")
        obs = jnp.linspace(-1.0, 1.0, 14)
    batch = jnp.broadcast_to(obs, (args.particles,) + obs.shape)
    logits = jax.jit(jax.vmap(policy.logits))
    jax.block_until_ready(logits(batch))  # compile + first forward
    t0 = time.perf_counter()
    z = jax.block_until_ready(logits(batch))
    ms = (time.perf_counter() - t0) * 1e3
    actions = policy.decode(psmc.sample_chunk(jax.random.key(0), policy, obs, 0.6))
    print(f"{policy}: logits {tuple(z.shape)} in {ms:.1f} ms (one forward of batch {args.particles}); "
          f"a chunk at T=0.6 decodes to actions {tuple(actions.shape)}:")
    print(np.array2string(np.asarray(actions), precision=3, suppress_small=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
