"""BiFlow (EgoTraj-Bench paper, section IV): a future stream and a history-reconstruction
stream that share one noise-aware context encoder, with EgoAnchor modulating the future.

Architecture, as the released code (docs/predictors.md#biflow):
- encoder input per step: [abs, rel, vel] (metres, rotated), the validity flag and the
  official constant-zero "frame score" channel (8 x 8 = 64 per agent); social stage,
  agent-identity encoding PE_A, scene stage; padded agents masked everywhere;
- EgoAnchor: agent anchor LN -> ReLU -> Linear on H_enc, scene anchor the same on the
  masked mean of H_enc; the anchor token (agent * mask + scene) fills the 4th fusion slot
  of the future stream and drives a zero-initialised FiLM in every future decoder block;
- two FlowStreams (future 24-d, history 16-d) with shared time MLP, branch embedding,
  K and agent embeddings and post-fusion MLP; the history stream has no FiLM and a zero
  anchor slot; it is trained with weight 0.5 at t_pst = clamp(t + 0.05 N(0, 1)).

Switches: `social_interaction`, `ego_anchor`, `shared_encoder` (the ablation of the
paper's table III; without a shared encoder the history stream has its own encoder),
`history_target` ("noisy": the observed history, as the released code; "clean": the clean
past, as the paper says), `agent_index` (off: the model is permutation equivariant over
agents). At inference the history stream is skipped unless asked for (`history_at_inference`
or `predict(..., with_history=True)`); it cannot change the future output (tested).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from egotraj_bench.predictors import transform
from egotraj_bench.predictors.flow_common import (
    FLOW_BUDGETS,
    FlowNet,
    FlowPredictor,
    euler_update,
    scale_input,
    wta_loss,
)
from egotraj_bench.predictors.flow_layers import ContextEncoder, FlowStream
from torch import nn

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN


class EgoAnchor(nn.Module):
    """Agent and scene anchors from H_enc (docs/predictors.md#biflow)."""

    def __init__(self, d: int):
        super().__init__()
        self.agent = nn.Sequential(nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, d))
        self.scene = nn.Sequential(nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, d))

    def forward(self, h_enc: torch.Tensor, agent_mask: torch.Tensor) -> torch.Tensor:
        """Anchor tokens [B, A, d] = Ach_agent * mask + Ach_scene."""
        weight = agent_mask.to(h_enc.dtype)[..., None]
        mean = (h_enc * weight).sum(1) / weight.sum(1).clamp(min=1)
        return self.agent(h_enc) * weight + self.scene(mean)[:, None]


class BiFlowNet(FlowNet):
    """The two-stream network; `loss` trains both, `sample_future` runs the future only."""

    def __init__(self, *, d_model: int, max_agents: int, encoder_social_layers: int, encoder_scene_layers: int,
                 fuser_heads: int, decoder_blocks: int, decoder_heads: int, ff_mult: int, dropout: float,
                 social_interaction: bool, agent_index: bool, ego_anchor: bool, shared_encoder: bool,
                 history_weight: float, past_time_jitter: float, past_scale: float, **common: Any):
        super().__init__(d_model=d_model, max_agents=max_agents, agent_index=agent_index, **common)
        self.history_weight = history_weight
        self.past_time_jitter = past_time_jitter
        self.past_scale = past_scale  # metres per normalised unit of the history target

        def encoder() -> ContextEncoder:
            return ContextEncoder(OBS_LEN * 8, d_model, max_agents, social_layers=encoder_social_layers,
                                  scene_layers=encoder_scene_layers, ff_mult=ff_mult, dropout=dropout,
                                  social=social_interaction, agent_index=agent_index)

        stream = dict(fuser_heads=fuser_heads, decoder_blocks=decoder_blocks, decoder_heads=decoder_heads,
                      ff_mult=ff_mult, dropout=dropout)
        slots = 4 if ego_anchor else 3
        self.encoder = encoder()
        self.history_encoder = None if shared_encoder else encoder()
        self.anchor = EgoAnchor(d_model) if ego_anchor else None
        self.branch_emb = nn.Embedding(2, d_model)  # 0 = history, 1 = future
        self.future_stream = FlowStream(PRED_LEN * 2, d_model, slots=slots, film=ego_anchor, **stream)
        self.history_stream = FlowStream(OBS_LEN * 2, d_model, slots=slots, film=False, **stream)

    def encoder_input(self, batch: transform.FlowBatch) -> torch.Tensor:
        """[B, A, 64]: per step [abs, rel, vel, valid, 0] (the last is the official zero channel)."""
        b, a = batch.past.shape[:2]
        zero = torch.zeros_like(batch.valid)
        return torch.cat([self.features(batch), batch.valid[..., None], zero[..., None]], dim=-1).reshape(b, a, -1)

    def context(self, batch: transform.FlowBatch, history: bool = False) -> dict[str, Any]:
        """History-only quantities of both streams; the history stream's only when asked."""
        inputs = self.encoder_input(batch)
        mask = batch.agent_mask
        h_enc = self.encoder(inputs, mask)
        anchor = self.anchor(h_enc, mask) if self.anchor is not None else None
        ctx: dict[str, Any] = {
            "future": self.future_stream.prepare(h_enc, mask, anchor, anchor),
            "queries": self.queries(inputs.shape[1]),
        }
        if history:
            h_hist = h_enc if self.history_encoder is None else self.history_encoder(inputs, mask)
            ctx["history"] = self.history_stream.prepare(h_hist, mask)
        return ctx

    def _temb(self, t: torch.Tensor, branch: int) -> tuple[torch.Tensor, torch.Tensor]:
        temb = self.time_embedding(t)
        return temb, temb + self.branch_emb.weight[branch]

    def future(self, ctx, state, t, drop=None):
        temb, temb_fuse = self._temb(t, 1)
        return self.future_stream(ctx["future"], state, temb, temb_fuse, ctx["queries"], self.post, drop)

    def history(self, ctx, state, t, drop=None):
        temb, temb_fuse = self._temb(t, 0)
        return self.history_stream(ctx["history"], state, temb, temb_fuse, ctx["queries"], self.post, drop)

    def loss(self, batch: transform.FlowBatch) -> tuple[torch.Tensor, dict[str, float]]:
        ctx = self.context(batch, history=True)
        b = batch.past.shape[0]
        t_fut = self.train_times(b)
        t_pst = (t_fut + self.past_time_jitter * torch.randn(b, device=t_fut.device)).clamp(0.0, 1.0)
        y_state, y_drop = self.flow_input(batch.future, t_fut)
        x_state, x_drop = self.flow_input(batch.hist_target, t_pst)
        y_est, y_logits = self.future(ctx, y_state, t_fut, y_drop)
        x_est, x_logits = self.history(ctx, x_state, t_pst, x_drop)
        f_reg, f_cls = wta_loss(y_est, batch.future, y_logits, batch.agent_mask, self.fut_scale)
        p_reg, p_cls = wta_loss(x_est, batch.hist_target, x_logits, batch.agent_mask, self.past_scale)
        loss = f_reg + f_cls + self.history_weight * (p_reg + p_cls)
        parts = {"fut_reg": f_reg, "fut_cls": f_cls, "hist_reg": p_reg, "hist_cls": p_cls}
        return loss, {k: float(v.detach()) for k, v in parts.items()}

    @torch.no_grad()
    def sample_both(self, batch: transform.FlowBatch, grid: list[float], y_noise: torch.Tensor,
                    x_noise: torch.Tensor) -> dict[str, torch.Tensor]:
        """Integrate both ODEs on the same time grid (the official sampler, encoder cached)."""
        chunk = self.scene_chunk(batch)
        if batch.shape[0] > chunk:
            parts = [self.sample_both(batch.scenes(i, i + chunk), grid, y_noise[i:i + chunk], x_noise[i:i + chunk])
                     for i in range(0, batch.shape[0], chunk)]
            return {key: torch.cat([p[key] for p in parts]) for key in parts[0]}
        ctx = self.context(batch, history=True)
        b = y_noise.shape[0]
        y, x = y_noise, x_noise
        y_logits = x_logits = None
        for t, t_next in zip(grid[:-1], grid[1:], strict=True):
            tt = torch.full((b,), t, device=y.device)
            y_est, y_logits = self.future(ctx, scale_input(y, tt, self.sigma_data), tt)
            x_est, x_logits = self.history(ctx, scale_input(x, tt, self.sigma_data), tt)
            y = euler_update(y, y_est, t, t_next)
            x = euler_update(x, x_est, t, t_next)
        return {"future": y, "logits": y_logits, "history": x, "history_logits": x_logits}


class BiFlow(FlowPredictor):
    """BiFlow: dual-stream flow matching with EgoAnchor (EgoTraj-Bench paper)."""

    name: ClassVar[str] = "biflow"
    network: ClassVar[type[FlowNet]] = BiFlowNet
    default_config: ClassVar[dict[str, Any]] = {
        **FlowPredictor.default_config,
        "ego_anchor": True, "shared_encoder": True, "history_target": "noisy", "history_weight": 0.5,
        "past_time_jitter": 0.05, "history_at_inference": False,
    }
    budgets: ClassVar[dict[str, dict[str, Any]]] = FLOW_BUDGETS  # the same schedules as MoFlow

    def network_extra(self, stats: transform.NormStats) -> dict[str, Any]:
        target = self.resolved.get("history_target", "noisy")
        if target not in transform.HISTORY_TARGETS:
            raise ValueError(f"history_target must be one of {transform.HISTORY_TARGETS}, got {target!r}")
        return {"past_scale": stats.scale("past" if target == "noisy" else "past_gt")}

    def wants_history(self, with_history: bool | None) -> bool:
        return bool(self.resolved.get("history_at_inference")) if with_history is None else bool(with_history)

    def sample_batch(self, batch: transform.FlowBatch, grid: list[float], with_history: bool) -> dict[str, Any]:
        model = self.model
        y_noise = model.noise(batch.shape, PRED_LEN * 2, self.generator).to(self.device)  # future first, as official
        if not with_history:
            future, logits = model.sample_future(batch, grid, y_noise)
            return {"future": future, "logits": logits}
        x_noise = model.noise(batch.shape, OBS_LEN * 2, self.generator).to(self.device)
        out = model.sample_both(batch, grid, y_noise, x_noise)
        low, high = self.stats.pair("past" if self.resolved["history_target"] == "noisy" else "past_gt")
        hist = transform.denormalize(out["history"], low, high).unflatten(-1, (OBS_LEN, 2))  # [B, K, A, 8, 2]
        best = out["history_logits"].argmax(dim=1)  # [B, A]: top-scored reconstruction per agent
        index = best[:, None, :, None, None].expand(-1, 1, -1, OBS_LEN, 2)
        out["history"] = hist.gather(1, index).squeeze(1)  # [B, A, 8, 2]
        return out
