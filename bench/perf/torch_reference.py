"""A straightforward eager PyTorch implementation of Algorithm A1, the comparison point of ``bench perf``.

This is how a research codebase built on torch would write chunk-level Power-SMC (paper.md 3.2,
A.6, Appendix C): eager ops under ``torch.no_grad``, particles batched along the first axis,
Python loops over the P chunks and the K low-level steps, ``torch.distributions.Categorical`` for
the tempered proposal and its log-probabilities, token histories copied at each resampling, and
torch's global RNG (seeded with ``torch.manual_seed``). It is NOT part of psmc and psmc never
imports it. Target "policy" only (the benchmarks' target).

Ported from the JAX code with the same weights and constants:
- the policy: ``policies.torch_mlp.TorchMLPHead``, the MLP chunk head of ``policies.mlp`` + the bin
  decoding of ``policies.binned`` (the torch bridge's parity port uses the same module);
- ``TorchToyWorld``: ``worldmodels.toy.ToyWorld.observe`` / ``step`` (per-step noise passed
  explicitly to ``step_once`` so tests can feed the JAX world's noise and compare transitions);
- ``TorchTabularPolicy`` / ``TorchTabularWorld``: ``policies.tabular`` / ``worldmodels.discrete``
  (for the tests against the exact oracle).
States are dicts of tensors with a leading particle axis.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from worldmodels import toy as toy_mod


def _t(x, dtype=None) -> torch.Tensor:
    return torch.as_tensor(np.array(x), dtype=dtype)  # a writable copy


# ---------------------------------------------------------------- policies

class TorchTabularPolicy:
    """policies.tabular.TabularPolicy in torch: logits = table[state]; tokens are the actions."""

    def __init__(self, table):
        self.table = _t(table, torch.float32)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.table[obs]

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens


# ---------------------------------------------------------------- worlds

def index_states(states: dict, idx: torch.Tensor) -> dict:
    """Gathers particles ``idx`` from every tensor of a batched state dict."""
    return {k: v[idx] for k, v in states.items()}


def broadcast_states(state0: dict, num: int) -> dict:
    """``num`` copies of one unbatched state dict."""
    return {k: v.unsqueeze(0).expand((num,) + tuple(v.shape)).clone() for k, v in state0.items()}


class TorchToyWorld:
    """worldmodels.toy.ToyWorld ported to torch, batched over particles (leading axis N)."""

    FIELDS = ("gripper", "closed", "held", "obj_pos", "obj_present", "obj_id", "rec_pos", "rec_present",
              "rec_id", "target_obj", "target_rec", "phrase_id", "table_id", "t")

    def __init__(self, jax_world):
        w = jax_world
        for name in ("obj_appearance", "obj_name", "grasp_offset", "rec_appearance", "rec_name", "table_appearance",
                     "phrase_maps", "textures", "noise_patterns", "perception_scale"):
            setattr(self, name, _t(getattr(w, name), torch.float32))
        self.texture_mix, self.noise_mix = float(w.texture_mix), float(w.noise_mix)
        self.reposition_step = int(w.reposition_step)
        for name in ("v_max", "sigma_motion", "grasp_p_max", "grasp_sigma", "slip_base", "slip_speed",
                     "receptacle_radius", "push_radius"):
            setattr(self, name, float(getattr(w, name)))
        self.chunk_len, self.action_dim = toy_mod.CHUNK_LEN, toy_mod.ACTION_DIM
        self.obj_centre = torch.tensor(toy_mod.OBJ_CENTRE, dtype=torch.float32)
        self.obj_half = torch.tensor(toy_mod.OBJ_HALF, dtype=torch.float32)
        self.layout = toy_mod.OBS_LAYOUT

    @classmethod
    def state_from_jax(cls, state) -> dict:
        """A torch state dict (unbatched or batched, as given) from a ToyState."""
        out = {}
        for name in cls.FIELDS:
            v = np.asarray(getattr(state, name))
            out[name] = torch.as_tensor(v.astype(np.int64) if v.dtype.kind in "iu" else v.copy())
        return out

    # ---- observation
    def observe(self, s: dict, tex_idx: torch.Tensor | None = None, noise_idx: torch.Tensor | None = None):
        """float[N, 52] observations (ToyWorld.observe). Pattern indices drawn from torch's RNG
        unless given (long[N, 2] and long[N])."""
        n = s["gripper"].shape[0]
        rows = torch.arange(n)
        g = s["gripper"]
        parts = [g, s["closed"].float()[:, None], (s["held"] >= 0).float()[:, None]]
        for k in range(toy_mod.MAX_OBJECTS):
            m = s["obj_present"][:, k].float()[:, None]
            p = s["obj_pos"][:, k]
            parts += [m, m * p, m * (p - g), m * self.obj_appearance[s["obj_id"][:, k]]]
        for k in range(toy_mod.MAX_RECEPTACLES):
            m = s["rec_present"][:, k].float()[:, None]
            p = s["rec_pos"][:, k]
            parts += [m, m * p, m * (p - g), m * self.rec_appearance[s["rec_id"][:, k]]]
        names = torch.cat([self.obj_name[s["obj_id"][rows, s["target_obj"]]],
                           self.rec_name[s["rec_id"][rows, s["target_rec"]]]], dim=-1)
        phrase = torch.einsum("nij,nj->ni", self.phrase_maps[s["phrase_id"]], names)
        parts += [torch.tanh(phrase), self.table_appearance[s["table_id"]]]
        x = torch.cat(parts, dim=-1)
        if tex_idx is None:
            tex_idx = torch.randint(0, toy_mod.NUM_PATTERNS, (n, toy_mod.MAX_OBJECTS))
        if noise_idx is None:
            noise_idx = torch.randint(0, toy_mod.NUM_PATTERNS, (n,))
        for k in range(toy_mod.MAX_OBJECTS):
            sl = self.layout[f"obj{k}_appearance"]
            m = s["obj_present"][:, k].float()[:, None]
            x[:, sl] = (1.0 - self.texture_mix) * x[:, sl] + self.texture_mix * m * self.textures[tex_idx[:, k]]
        return x + self.noise_mix * self.perception_scale * self.noise_patterns[noise_idx]

    # ---- dynamics
    def success(self, s: dict) -> torch.Tensor:
        rows = torch.arange(s["gripper"].shape[0])
        d = torch.linalg.norm(s["obj_pos"][rows, s["target_obj"]] - s["rec_pos"][rows, s["target_rec"]], dim=-1)
        return (s["held"] != s["target_obj"]) & (d < self.receptacle_radius)

    def step_once(self, s: dict, action: torch.Tensor, noise: dict) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """One low-level step for N particles (ToyWorld.step_once). action float[N, 3]; noise:
        rep float[N, 2] in [-1, 1), eps float[N, 2] ~ N(0, 1), grasp float[N] in (0, 1), slip float[N]."""
        n = action.shape[0]
        rows = torch.arange(n)
        a = action.float().clamp(-1.0, 1.0)
        obj_pos, held = s["obj_pos"].clone(), s["held"].clone()
        # 1. reposition
        do_rep = s["t"] == self.reposition_step
        new_pos = self.obj_centre + self.obj_half * noise["rep"]
        moved = obj_pos.clone()
        moved[rows, s["target_obj"]] = new_pos
        obj_pos = torch.where(do_rep[:, None, None], moved, obj_pos)
        held = torch.where(do_rep & (held == s["target_obj"]), torch.full_like(held, -1), held)
        lp = torch.where(do_rep, torch.tensor(-math.log(4.0 * toy_mod.OBJ_HALF[0] * toy_mod.OBJ_HALF[1])),
                         torch.tensor(0.0))
        # 2. motion
        eps = noise["eps"]
        disp = self.v_max * a[:, :2] + self.sigma_motion * eps
        g = (s["gripper"] + disp).clamp(-1.0, 1.0)
        lp = lp + torch.sum(-0.5 * eps**2 - 0.5 * math.log(2 * math.pi) - math.log(self.sigma_motion), dim=-1)
        close_cmd = a[:, 2] > 0.0
        holding = held >= 0
        hidx = held.clamp(min=0)
        offsets = self.grasp_offset[s["obj_id"]]  # [N, 2, 2]
        # 3. carrying, slipping, releasing
        carried = obj_pos.clone()
        carried[rows, hidx] = g - offsets[rows, hidx]
        obj_pos = torch.where(holding[:, None, None], carried, obj_pos)
        carrying = holding & close_cmd
        p_slip = (self.slip_base + self.slip_speed * torch.sum(a[:, :2] ** 2, dim=-1)).clamp(1e-6, 1.0 - 1e-6)
        slip = carrying & (noise["slip"] < p_slip)
        lp = lp + torch.where(carrying, torch.where(slip, torch.log(p_slip), torch.log1p(-p_slip)), 0.0)
        dropped = holding & (slip | ~close_cmd)
        drop_pos = obj_pos[rows, hidx]
        d_rec = torch.linalg.norm(s["rec_pos"] - drop_pos[:, None], dim=-1)
        d_rec = torch.where(s["rec_present"], d_rec, torch.tensor(float("inf")))
        r_near = torch.argmin(d_rec, dim=-1)
        settle = dropped & (d_rec[rows, r_near] < self.receptacle_radius)
        settled = obj_pos.clone()
        settled[rows, hidx] = 0.5 * (drop_pos + s["rec_pos"][rows, r_near])
        obj_pos = torch.where(settle[:, None, None], settled, obj_pos)
        held = torch.where(dropped, torch.full_like(held, -1), held)
        # 4. grasp attempt
        attempt = ~holding & close_cmd & ~s["closed"]
        d2 = torch.sum((g[:, None] - (obj_pos + offsets)) ** 2, dim=-1)
        d2 = torch.where(s["obj_present"], d2, torch.tensor(float("inf")))
        nearest = torch.argmin(d2, dim=-1)
        log_p = math.log(self.grasp_p_max) - d2[rows, nearest] / (2.0 * self.grasp_sigma**2)
        log_p = log_p.clamp(min=-80.0)
        got = attempt & (torch.log(noise["grasp"]) < log_p)
        lp = lp + torch.where(attempt, torch.where(got, log_p, torch.log1p(-torch.exp(log_p))), 0.0)
        held = torch.where(got, nearest, held)
        # 5. pushing
        pushing = close_cmd & (held < 0)
        seg = g - s["gripper"]  # swept segment of this step [N, 2]
        u = ((obj_pos - s["gripper"][:, None]) * seg[:, None]).sum(-1) / torch.sum(seg * seg, -1, keepdim=True).clamp(min=1e-12)
        closest = s["gripper"][:, None] + u.clamp(0.0, 1.0)[..., None] * seg[:, None]
        near = torch.linalg.norm(obj_pos - closest, dim=-1) < self.push_radius
        pushed = pushing[:, None] & near & s["obj_present"]
        obj_pos = torch.where(pushed[..., None], obj_pos + disp[:, None], obj_pos).clamp(-1.0, 1.0)
        new = dict(s, gripper=g, closed=close_cmd, held=held, obj_pos=obj_pos, t=s["t"] + 1)
        return new, self.success(new), lp

    def draw_noise(self, n: int) -> dict:
        """One step's noise for n particles from torch's global RNG (same laws as the JAX world)."""
        return {"rep": torch.rand(n, 2) * 2.0 - 1.0, "eps": torch.randn(n, 2),
                "grasp": torch.rand(n).clamp(min=1e-38), "slip": torch.rand(n)}

    def step(self, s: dict, actions: torch.Tensor, noises: list[dict] | None = None) -> tuple[dict, dict]:
        """One chunk: actions float[N, K, 3]; noise per low-level step from torch's RNG unless given."""
        n = actions.shape[0]
        ok, lps = [], []
        for k in range(actions.shape[1]):
            noise = noises[k] if noises is not None else self.draw_noise(n)
            s, success, lp = self.step_once(s, actions[:, k], noise)
            ok.append(success)
            lps.append(lp)
        return s, {"success": torch.stack(ok, dim=1), "log_prob": torch.stack(lps, dim=1).sum(dim=1)}


class TorchTabularWorld:
    """worldmodels.discrete.TabularWorld in torch: state {"s": long[N]}; next state ~ T(. | s, c)."""

    def __init__(self, log_transition, num_bins: int):
        self.log_transition = _t(log_transition, torch.float32)
        self.num_bins = int(num_bins)

    def observe(self, s: dict) -> torch.Tensor:
        return s["s"]

    def step(self, s: dict, tokens: torch.Tensor) -> tuple[dict, dict]:
        radix = self.num_bins ** torch.arange(tokens.shape[-1] - 1, -1, -1)
        chunk = (tokens * radix).sum(-1)
        row = self.log_transition[s["s"], chunk]
        nxt = torch.distributions.Categorical(logits=row).sample()
        return {"s": nxt}, {"log_prob": row.gather(-1, nxt[:, None])[:, 0]}


# ---------------------------------------------------------------- the sampler

def chunk_exponents(alpha: float, horizon: int, ramp_chunks: int) -> list[float]:
    """a_0..a_{P-1} and a_P = alpha (psmc.schedule.chunk_exponents in Python floats)."""
    if ramp_chunks == 0:
        return [float(alpha)] * (horizon + 1)
    exps = [1.0 + (alpha - 1.0) * min(m + 1, ramp_chunks) / ramp_chunks for m in range(horizon)]
    return exps + [float(alpha)]


def systematic_resample(weights: torch.Tensor, num: int, u: torch.Tensor | None = None) -> torch.Tensor:
    """long[num] ancestors by systematic resampling of (unnormalised) weights float[N]."""
    if u is None:
        u = torch.rand(())
    cdf = torch.cumsum(weights / weights.sum(), dim=0)
    positions = (torch.arange(num, dtype=cdf.dtype) + u) / num
    return torch.searchsorted(cdf, positions, right=True).clamp(max=weights.shape[0] - 1)


def incremental_log_weight(logits: torch.Tensor, tokens: torch.Tensor, exponent: float) -> tuple:
    """(a_m log q - log q_beta, log q, log q_beta), each float[N], for logits float[N, J, B] (3.2)."""
    base = torch.distributions.Categorical(logits=logits)
    proposal = torch.distributions.Categorical(logits=logits * exponent)
    log_q = base.log_prob(tokens).sum(-1)
    log_q_beta = proposal.log_prob(tokens).sum(-1)
    return exponent * log_q - log_q_beta, log_q, log_q_beta


@torch.no_grad()
def torch_power_smc(policy, world, state0: dict, config) -> dict[str, Any]:
    """Algorithm A1 (target "policy") in eager torch at ``config``'s N, P, alpha, kappa, ramp and ESS-check
    interval (a ``psmc.PowerSMCConfig``, read as Python numbers). ``state0`` is one unbatched state dict.

    Returns tokens long[N, P, J] (full plans), log_weights float[N] (normalised), log_evidence
    float, ess float[P] (before resampling), resampled bool[P]. Draws from torch's global RNG.
    """
    n, horizon, resample_every = config.num_particles, config.horizon, config.resample_every
    ess_threshold = float(config.ess_threshold)
    exps = chunk_exponents(float(config.alpha), horizon, config.ramp_chunks)
    states = broadcast_states(state0, n)
    log_w = torch.zeros(n)
    log_score = torch.zeros(n)
    log_evidence = 0.0
    history = None
    ess_list, resampled = [], []
    for m in range(horizon):
        a_now, a_next = exps[m], exps[m + 1]
        logits = policy(world.observe(states))
        tokens = torch.distributions.Categorical(logits=logits * a_now).sample()
        inc, log_q, _ = incremental_log_weight(logits, tokens, a_now)
        states, _ = world.step(states, policy.decode(tokens))
        history = tokens[:, None] if history is None else torch.cat([history, tokens[:, None]], dim=1)
        log_score = log_score + log_q
        new_w = log_w + inc + (a_next - a_now) * log_score  # exact ramp reweighting (A.6)
        log_evidence += float(torch.logsumexp(new_w, 0) - torch.logsumexp(log_w, 0))
        w = torch.softmax(new_w, dim=0)
        ess = float(1.0 / torch.sum(w**2))
        ess_list.append(ess)
        do = (m + 1) % resample_every == 0 and ess < ess_threshold * n
        resampled.append(do)
        if do:
            idx = systematic_resample(w, n)
            states = index_states(states, idx)
            history = history[idx]
            log_score = log_score[idx]
            log_w = torch.zeros(n)
        else:
            log_w = new_w
    return {"tokens": history, "log_weights": torch.log_softmax(log_w, dim=0), "log_evidence": log_evidence,
            "ess": ess_list, "resampled": resampled}
