"""MoFlow (flow-matching trajectory predictor) and the flow core that BiFlow builds on.

What is shared with BiFlow (spec sections 2-3, 6.1): a transformer context encoder over the
observed history, K = 20 learned query slots that start from ONE tied noise draw per agent
(so the K candidates are joint scene hypotheses from a single ODE integration), a fuser
that attends across K and across agents, a decoder of blocks [time adaLN, K-to-K
attention, (anchor FiLM), agent-to-agent attention], regression + classification heads
that predict the clean sample directly (`pred_data`), logit-normal(-0.5, 1.5) training
times, input scaling with sigma_data = 0.13, embedding drop with probability
sigmoid(20 (t - 0.5)) per scene, and the agent-wise winner-take-all loss in metres with a
cross-entropy on the winner.

How this MoFlow differs from the official ETH-UCY code (spec 6.2): the official decoder
re-reads the ORIGINAL query tokens in every block, so only the last block's attention
counts and the time adaLN output is thrown away. Here each block refines the running state
(the decoder BiFlow uses). The official ETH variant also has no padding mask (fixed A);
here every cross-agent attention masks padded agents and the loss averages real agents
per scene, so multi-agent scenes of any size batch correctly.

Performance notes: the encoder (and everything that depends only on the history: the
context part of the fusion layer, the FiLM parameters) is computed once per batch and
reused at every ODE step; K and agents are folded into the token axis, so every linear
layer is one big matmul over B * K * A tokens.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, Observation, SceneSet
from predictors import transform
from predictors.base import Prediction
from predictors.torch_base import TorchPredictor

SOLVERS = ("euler", "lin_poly")


# ------------------------------------------------------------------ building blocks
# Decoder tokens (scenes x K x agents) per sampling pass: passes of ~1-2k tokens keep the FFN
# activations in cache and bound the memory of big batches. At the paper width and batch 64,
# BiFlow measured +19% rows/s over one pass on one busy core, +4% on 2 idle cores
# (tests/perf/flow_speed.py prints both).
SAMPLE_CHUNK_TOKENS = 1280


def dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Inverted dropout with a mask from 16 random bits per element (keep probability
    1 - p to within 2e-5): on CPU this is about twice as fast as `F.dropout`, whose
    per-element Bernoulli draws cost more than the layer's matmuls."""
    if not training or p <= 0.0:
        return x
    n = x.numel()
    bits = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64).view(torch.int16)[:n]
    keep = bits.view(x.shape) >= int(round(-32768 + p * 65536))
    return x * (keep * (1.0 / (1.0 - p)))


class TransformerLayer(nn.Module):
    """Post-norm transformer encoder layer (the layout and parameter count of PyTorch's
    `TransformerEncoderLayer`: ReLU FFN, dropout 0.1 on attention weights and after
    attention, inside and after the FFN) attending along one axis of a [..., L, ..., d] tensor.

    Tokens are processed as a contiguous [N, L, d] block, so q/k/v are 4-D strided views
    that SDPA's fused CPU kernel takes without copies (5-D or permuted inputs are about 4x
    slower there). In training with dropout the attention is written out (SDPA would fall
    back to its slow unfused path anyway).
    """

    def __init__(self, d: int, heads: int, ff: int, dropout: float = 0.1):
        super().__init__()
        if d % heads:
            raise ValueError(f"width {d} is not divisible by {heads} heads")
        self.heads = heads
        self.in_proj = nn.Linear(d, 3 * d)
        self.out_proj = nn.Linear(d, d)
        self.linear1 = nn.Linear(d, ff)
        self.linear2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.dropout = dropout

    def forward(self, x: torch.Tensor, axis: int, key_padding: torch.Tensor | None = None,
                self_only: bool = False) -> torch.Tensor:
        """`axis` indexes the attended dimension of x (not counting the feature one).

        `key_padding` [B, L] (True = real) masks padded keys; B is x's first dimension and
        every axis between B and the attended one is broadcast. `self_only` lets every
        token attend only to itself (switches cross-token attention off).
        """
        moved = x.movedim(axis, -2)
        shape = moved.shape
        tokens = moved.reshape(-1, shape[-2], shape[-1])
        mask = None
        if self_only:
            mask = torch.eye(shape[-2], dtype=torch.bool)
        elif key_padding is not None:
            lead = shape[:-2]
            mask = key_padding.view(lead[0], *([1] * (len(lead) - 1)), shape[-2])
            mask = mask.expand(*lead, shape[-2]).reshape(-1, 1, 1, shape[-2])
        out = self.block(tokens, mask)
        return out.view(shape).movedim(-2, axis)

    def block(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """The layer on contiguous tokens [N, L, d] with an SDPA-style boolean mask."""
        n, length, d = x.shape
        heads = self.heads
        qkv = self.in_proj(x).view(n, length, 3, heads, d // heads)
        q, k, v = (qkv[:, :, i].transpose(1, 2) for i in range(3))  # [N, h, L, dh] views
        p = self.dropout if self.training else 0.0
        if p > 0.0:
            scores = torch.matmul(q, k.transpose(-1, -2)) * (d // heads) ** -0.5
            if mask is not None:
                scores = scores.masked_fill(~mask, float("-inf"))
            att = torch.matmul(dropout(scores.softmax(-1), p, True), v)
        else:
            att = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        att = att.transpose(1, 2).reshape(n, length, d)
        x = self.norm1(x + dropout(self.out_proj(att), p, self.training))
        ff = self.linear2(dropout(F.relu_(self.linear1(x)), p, self.training))
        return self.norm2(x + dropout(ff, p, self.training))


def mlp(dims: list[int]) -> nn.Sequential:
    """Linear layers with (in-place) ReLU between them, none after the last."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def sinusoidal(x: torch.Tensor, dim: int) -> torch.Tensor:
    """[..., dim] embedding: dim/2 frequencies exp(-j ln(1e4) / (dim/2 - 1)), [sin, cos]."""
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / max(half - 1, 1))
    arg = x.float()[..., None] * freq
    return torch.cat([arg.sin(), arg.cos()], dim=-1)


class ContextEncoder(nn.Module):
    """History encoder (spec 2.1): social stage (width 2d) + agent identity + scene stage.

    `social=False` restricts both attention stacks to self-attention of each agent with
    itself (no cross-agent information: the ablation's missing "social interaction").
    `agent_index=False` drops the agent-identity encoding, making the encoder permutation
    equivariant over agents.
    """

    def __init__(self, in_dim: int, d: int, max_agents: int, *, social_layers: int = 2,
                 scene_layers: int = 4, scene_heads: int = 8, ff_mult: int = 4, dropout: float = 0.1,
                 social: bool = True, agent_index: bool = True):
        super().__init__()
        self.social = social
        self.agent_index = agent_index
        self.max_agents = max_agents
        self.input = nn.Linear(in_dim, 2 * d, bias=False)
        self.social_layers = nn.ModuleList(TransformerLayer(2 * d, 2, 2 * d, dropout) for _ in range(social_layers))
        self.reduce = nn.Linear(2 * d, d)
        if agent_index:
            self.index_sin = mlp([d, d, d])
            self.index_table = nn.Embedding(max_agents, d)
            self.index_fuse = mlp([2 * d, d, d])
        self.scene_layers = nn.ModuleList(TransformerLayer(d, scene_heads, ff_mult * d, dropout)
                                          for _ in range(scene_layers))

    def identity(self, num_agents: int) -> torch.Tensor:
        """PE_A [A, d]: MLP of [MLP(sinusoid(a)), table(a)]; rows past the table reuse its last entry."""
        index = torch.arange(num_agents)
        sin = self.index_sin(sinusoidal(index, self.index_table.embedding_dim))
        table = self.index_table(index.clamp(max=self.max_agents - 1))
        return self.index_fuse(torch.cat([sin, table], dim=-1))

    def forward(self, inputs: torch.Tensor, agent_mask: torch.Tensor) -> torch.Tensor:
        """inputs [B, A, F], agent_mask [B, A] -> H_enc [B, A, d]."""
        self_only = not self.social
        h0 = self.input(inputs)
        h = h0
        for layer in self.social_layers:
            h = layer(h, 1, agent_mask, self_only)
        h = self.reduce(h0 + h)
        if self.agent_index:
            h = h + self.identity(inputs.shape[1])
        for layer in self.scene_layers:
            h = layer(h, 1, agent_mask, self_only)
        return h


class DecoderBlock(nn.Module):
    """Time adaLN -> K-to-K attention -> (anchor FiLM) -> agent-to-agent attention.

    The modulation layers are zero-initialised, so every block starts as plain attention.
    """

    def __init__(self, d: int, heads: int, ff: int, dropout: float, film: bool):
        super().__init__()
        self.time_mod = nn.Linear(d, 2 * d)
        self.k_layer = TransformerLayer(d, heads, ff, dropout)
        self.film_norm = nn.LayerNorm(d) if film else None
        self.film = nn.Linear(d, 2 * d) if film else None
        self.a_layer = TransformerLayer(d, heads, ff, dropout)
        for layer in (self.time_mod, self.film):
            if layer is not None:
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    def film_params(self, anchor: torch.Tensor) -> torch.Tensor:
        """(shift, scale) [B, 1, A, 2d] from the anchor tokens [B, A, d] (constant over K and t)."""
        return self.film(F.silu(self.film_norm(anchor)))[:, None]

    def forward(self, q: torch.Tensor, temb: torch.Tensor, film: torch.Tensor | None,
                agent_mask: torch.Tensor) -> torch.Tensor:
        shift, scale = self.time_mod(F.silu(temb))[:, None, None].chunk(2, dim=-1)
        q = torch.addcmul(shift, q, 1 + scale)  # q (1 + scale) + shift in one pass
        q = self.k_layer(q, 1)
        if film is not None:
            shift, scale = film.chunk(2, dim=-1)
            q = torch.addcmul(shift, q, 1 + scale)
        return self.a_layer(q, 2, agent_mask)


@dataclass
class StreamContext:
    """What one stream reuses at every ODE step: the history-only part of its fusion layer,
    the FiLM parameters of each block, and the agent mask."""

    fused: torch.Tensor  # [B, 1, A, d]
    films: list[torch.Tensor | None]
    agent_mask: torch.Tensor  # [B, A] bool


class FlowStream(nn.Module):
    """Fuser, decoder and heads of one flow stream (spec 2.4-2.6).

    Fusion input slots, in order: [H_enc, state embedding, time(+branch), anchor]; `slots`
    is 3 (no anchor: MoFlow) or 4 (BiFlow; the history stream leaves its anchor slot zero).
    """

    def __init__(self, state_dim: int, d: int, *, slots: int, film: bool, fuser_heads: int = 4,
                 decoder_blocks: int = 4, decoder_heads: int = 8, ff_mult: int = 4, dropout: float = 0.1):
        super().__init__()
        self.d = d
        self.state_mlp = mlp([state_dim, d, d, d])
        self.fuser_k = TransformerLayer(d, fuser_heads, ff_mult * d, dropout)
        self.fuser_a = TransformerLayer(d, fuser_heads, ff_mult * d, dropout)
        self.fuse = nn.Linear(slots * d, d)
        self.fuse_out = nn.Sequential(nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, d))
        self.blocks = nn.ModuleList(DecoderBlock(d, decoder_heads, ff_mult * d, dropout, film)
                                    for _ in range(decoder_blocks))
        self.reg_head = mlp([d, d, 2 * d, state_dim])
        self.cls_head = mlp([d, d, d, 1])

    def _slot(self, i: int) -> torch.Tensor:
        return self.fuse.weight[:, i * self.d:(i + 1) * self.d]

    def prepare(self, h_enc: torch.Tensor, agent_mask: torch.Tensor, anchor: torch.Tensor | None = None,
                film_anchor: torch.Tensor | None = None) -> StreamContext:
        fused = F.linear(h_enc, self._slot(0), self.fuse.bias)
        if anchor is not None:
            fused = fused + F.linear(anchor, self._slot(3))
        films = [blk.film_params(film_anchor) if (blk.film is not None and film_anchor is not None) else None
                 for blk in self.blocks]
        return StreamContext(fused[:, None], films, agent_mask)

    def forward(self, ctx: StreamContext, state: torch.Tensor, temb: torch.Tensor, temb_fuse: torch.Tensor,
                queries: torch.Tensor, post: nn.Module, drop: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """state [B, 1 or K, A, S] (input-scaled) -> clean-sample estimate [B, K, A, S], logits [B, K, A]."""
        e = self.state_mlp(state) + queries
        e = self.fuser_k(e, 1)
        e = self.fuser_a(e, 2, ctx.agent_mask)
        if drop is not None:
            e = e * (~drop).to(e.dtype)[:, None, None, None]
        fused = ctx.fused + F.linear(e, self._slot(1)) + F.linear(temb_fuse, self._slot(2))[:, None, None]
        q = post(self.fuse_out(fused) + queries)
        for block, film in zip(self.blocks, ctx.films, strict=True):
            q = block(q, temb, film, ctx.agent_mask)
        return self.reg_head(q), self.cls_head(q).squeeze(-1)


# ----------------------------------------------------------------- flow matching
def logit_normal(n: int, mean: float, std: float, generator: torch.Generator | None = None) -> torch.Tensor:
    return torch.sigmoid(mean + std * torch.randn(n, generator=generator))


def scale_input(state: torch.Tensor, t: torch.Tensor, sigma_data: float) -> torch.Tensor:
    """s_t / sqrt(sigma_data^2 t^2 + (1 - t)^2), clipped to [1e-4, 1e4] (fm_in_scaling)."""
    t = t.reshape(-1, *([1] * (state.dim() - 1)))
    return state / torch.sqrt(sigma_data**2 * t**2 + (1 - t) ** 2).clamp(1e-4, 1e4)


def emb_drop_mask(t: torch.Tensor) -> torch.Tensor:
    """Per scene: drop the state embedding with probability sigmoid(20 (t - 0.5))."""
    return torch.rand(t.shape) < torch.sigmoid(20 * (t - 0.5))


def time_grid(solver: str, steps: int) -> list[float]:
    """The S + 1 time points of a sampler, from 0 to 1."""
    if solver == "euler":
        return [i / steps for i in range(steps)] + [1.0]
    if solver == "lin_poly":  # official: S/2 linear steps of 1/1000, then (i/(S/2))^5 towards 1
        half = steps // 2
        first = [i / 1000.0 for i in range(half)]
        start = half / 1000.0
        second = [start + (1.0 - start) * (i / (steps - half)) ** 5 for i in range(steps - half + 1)]
        return first + second
    raise ValueError(f"unknown solver {solver!r}; solvers: {', '.join(SOLVERS)}")


def wta_loss(pred: torch.Tensor, target: torch.Tensor, logits: torch.Tensor, agent_mask: torch.Tensor,
             metres_per_unit: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Agent-wise winner-take-all: sum over steps of the L2 error in metres, min over K,
    cross-entropy on the winner; both averaged per scene over real agents, then over scenes.

    pred [B, K, A, 2T], target [B, A, 2T], logits [B, K, A], agent_mask [B, A].
    """
    b, k, a, _ = pred.shape
    diff = (pred - target[:, None]).unflatten(-1, (-1, 2)) * metres_per_unit
    err = diff.norm(dim=-1).sum(-1)  # [B, K, A]
    best = err.argmin(dim=1)  # [B, A]
    reg = err.gather(1, best[:, None]).squeeze(1)
    cls = F.cross_entropy(logits.permute(0, 2, 1).reshape(b * a, k), best.reshape(-1),
                          reduction="none").reshape(b, a)
    weight = agent_mask.to(pred.dtype)
    count = weight.sum(1).clamp(min=1)
    return ((reg * weight).sum(1) / count).mean(), ((cls * weight).sum(1) / count).mean()


def euler_update(state: torch.Tensor, estimate: torch.Tensor, t: float, t_next: float) -> torch.Tensor:
    """One step of v = (s1_hat - s_t) / (1 - t); landing on t = 1 gives the estimate itself."""
    if t_next >= 1.0:
        return estimate
    return state + (estimate - state) * ((t_next - t) / (1.0 - t))


# ---------------------------------------------------------------------- networks
class FlowNet(nn.Module):
    """Shared parts of the MoFlow and BiFlow networks: embeddings, sampling, the future loss."""

    def __init__(self, *, d_model: int, num_queries: int, max_agents: int, agent_index: bool,
                 sigma_data: float, t_mean: float, t_std: float, emb_drop: bool, tied_noise: bool,
                 fut_scale: float, feature_mean: list[float] | None = None, feature_std: list[float] | None = None,
                 **_: Any):
        super().__init__()
        # Optional per-channel standardisation of the 6 encoder features (off = official raw metres).
        mean = torch.tensor(feature_mean if feature_mean is not None else [0.0] * 6)
        std = torch.tensor(feature_std if feature_std is not None else [1.0] * 6)
        self.register_buffer("feature_mean", mean, persistent=True)
        self.register_buffer("feature_std", std, persistent=True)
        self.d = d_model
        self.num_queries = num_queries
        self.max_agents = max_agents
        self.agent_index = agent_index
        self.sigma_data = sigma_data
        self.t_mean, self.t_std = t_mean, t_std
        self.emb_drop = emb_drop
        self.tied_noise = tied_noise
        self.fut_scale = fut_scale  # metres per normalised unit of the future
        self.time_mlp = mlp([d_model, d_model, d_model])
        self.k_emb = nn.Embedding(num_queries, d_model)
        self.agent_emb = nn.Embedding(max_agents, d_model) if agent_index else None
        self.post = nn.Sequential(nn.Linear(d_model, d_model), nn.LayerNorm(d_model), nn.ReLU(inplace=True),
                                  nn.Linear(d_model, d_model))

    def features(self, batch: transform.FlowBatch) -> torch.Tensor:
        """The [abs, rel, vel] encoder features [B, A, 8, 6], standardised when configured."""
        return (batch.past - self.feature_mean) / self.feature_std

    def time_embedding(self, t: torch.Tensor) -> torch.Tensor:
        return self.time_mlp(sinusoidal(t * 1000.0, self.d))

    def queries(self, num_agents: int) -> torch.Tensor:
        """k_emb[k] + agent_emb[a] as [K, A, d] (or [K, 1, d] without agent indices)."""
        q = self.k_emb.weight[:, None, :]
        if self.agent_emb is not None:
            index = torch.arange(num_agents).clamp(max=self.max_agents - 1)
            q = q + self.agent_emb(index)[None]
        return q

    def noise(self, batch_shape: tuple[int, int], dim: int, generator: torch.Generator | None) -> torch.Tensor:
        """Start state [B, 1, A, dim] (tied over K) or [B, K, A, dim]."""
        b, a = batch_shape
        k = 1 if self.tied_noise else self.num_queries
        return torch.randn(b, k, a, dim, generator=generator)

    def train_times(self, b: int) -> torch.Tensor:
        return logit_normal(b, self.t_mean, self.t_std)

    def flow_input(self, target: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Noisy training state s_t = t s1 + (1 - t) s0 (input-scaled) and the emb-drop mask."""
        s1 = target[:, None]
        s0 = torch.randn_like(s1) if self.tied_noise else torch.randn_like(s1.expand(-1, self.num_queries, -1, -1))
        tt = t.reshape(-1, 1, 1, 1)
        state = scale_input(tt * s1 + (1 - tt) * s0, t, self.sigma_data)
        drop = emb_drop_mask(t) if self.emb_drop else None
        return state, drop

    # subclasses: context(batch) -> dict, future(ctx, state, t) -> (estimate, logits)
    def context(self, batch: transform.FlowBatch) -> dict[str, Any]:
        raise NotImplementedError

    def future(self, ctx: dict[str, Any], state: torch.Tensor, t: torch.Tensor,
               drop: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def scene_chunk(self, batch: transform.FlowBatch) -> int:
        """Scenes per sampling pass: about SAMPLE_CHUNK_TOKENS decoder tokens (K x agents each)."""
        return max(1, SAMPLE_CHUNK_TOKENS // (self.num_queries * batch.shape[1]))

    @torch.no_grad()
    def sample_future(self, batch: transform.FlowBatch, grid: list[float], noise: torch.Tensor,
                      recompute_context: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Integrate the future ODE from `noise`; returns the final state and the last logits.

        `recompute_context=True` re-encodes the history at every step, as the official code
        does; the result is the same (tested), only slower. Large batches run in chunks of
        scenes (scenes are independent), which keeps each pass's activations in cache.
        """
        chunk = self.scene_chunk(batch)
        if batch.shape[0] > chunk:
            parts = [self.sample_future(batch.scenes(i, i + chunk), grid, noise[i:i + chunk], recompute_context)
                     for i in range(0, batch.shape[0], chunk)]
            return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
        ctx = self.context(batch)
        b = noise.shape[0]
        state = noise
        logits = None
        for t, t_next in zip(grid[:-1], grid[1:], strict=True):
            if recompute_context:
                ctx = self.context(batch)
            tt = torch.full((b,), t)
            estimate, logits = self.future(ctx, scale_input(state, tt, self.sigma_data), tt)
            state = euler_update(state, estimate, t, t_next)
        return state, logits


class MoFlowNet(FlowNet):
    """MoFlow: one future stream conditioned on the encoded history (spec 6.2, fixed decoder)."""

    def __init__(self, *, d_model: int, max_agents: int, encoder_social_layers: int, encoder_scene_layers: int,
                 fuser_heads: int, decoder_blocks: int, decoder_heads: int, ff_mult: int, dropout: float,
                 social_interaction: bool, agent_index: bool, **common: Any):
        super().__init__(d_model=d_model, max_agents=max_agents, agent_index=agent_index, **common)
        self.encoder = ContextEncoder(OBS_LEN * 6, d_model, max_agents, social_layers=encoder_social_layers,
                                      scene_layers=encoder_scene_layers, ff_mult=ff_mult, dropout=dropout,
                                      social=social_interaction, agent_index=agent_index)
        self.stream = FlowStream(PRED_LEN * 2, d_model, slots=3, film=False, fuser_heads=fuser_heads,
                                 decoder_blocks=decoder_blocks, decoder_heads=decoder_heads, ff_mult=ff_mult,
                                 dropout=dropout)

    def context(self, batch: transform.FlowBatch) -> dict[str, Any]:
        b, a = batch.past.shape[:2]
        h_enc = self.encoder(self.features(batch).reshape(b, a, -1), batch.agent_mask)
        return {"future": self.stream.prepare(h_enc, batch.agent_mask), "queries": self.queries(a)}

    def future(self, ctx, state, t, drop=None):
        temb = self.time_embedding(t)
        return self.stream(ctx["future"], state, temb, temb, ctx["queries"], self.post, drop)

    def loss(self, batch: transform.FlowBatch) -> tuple[torch.Tensor, dict[str, float]]:
        ctx = self.context(batch)
        t = self.train_times(batch.past.shape[0])
        state, drop = self.flow_input(batch.future, t)
        estimate, logits = self.future(ctx, state, t, drop)
        reg, cls = wta_loss(estimate, batch.future, logits, batch.agent_mask, self.fut_scale)
        return reg + cls, {"fut_reg": float(reg.detach()), "fut_cls": float(cls.detach())}


# --------------------------------------------------------------------- predictors
class FlowPredictor(TorchPredictor):
    """Data handling, sampling and prediction shared by MoFlow and BiFlow."""

    network: ClassVar[type[FlowNet]] = MoFlowNet
    batch_invariant: ClassVar[bool] = False  # one tied noise draw per batch of scenes
    default_config: ClassVar[dict[str, Any]] = {
        "d_model": 128, "num_queries": 20, "max_agents": None, "encoder_social_layers": 2,
        "encoder_scene_layers": 4, "fuser_heads": 4, "decoder_blocks": 4, "decoder_heads": 8, "ff_mult": 4,
        "dropout": 0.1, "social_interaction": True, "agent_index": True, "sigma_data": 0.13, "t_mean": -0.5,
        "t_std": 1.5, "emb_drop": True, "tied_noise": True, "encoder_input_norm": False, "train_max_agents": None,
        "solver": "euler", "sampling_steps": 10,
        "predict_batch_size": 64, "predict_max_rows": 1024,
    }
    min_table_agents: ClassVar[int] = 16  # official table size for EgoTraj-TBD
    inference_only: ClassVar[tuple[str, ...]] = ("solver", "sampling_steps", "predict_batch_size",
                                                 "predict_max_rows", "history_at_inference")

    # ------------------------------------------------------------------ building
    def build(self, train: SceneSet | None, model_config: dict[str, Any]) -> None:
        if train is not None:
            self._train_features = transform.scene_features(train)
            self._train_sse = train.seq_start_end
            self.extra["stats"] = transform.compute_stats(self._train_features).to_dict()
            self.extra["max_agents"] = int(model_config["max_agents"] or max(self.min_table_agents, train.max_agents))
            past = self._train_features.past.reshape(-1, 6).astype(np.float64)
            self.extra["feature_mean"] = past.mean(0).tolist()
            self.extra["feature_std"] = np.maximum(past.std(0), 1e-3).tolist()
        stats = transform.NormStats.from_dict(self.extra["stats"])
        self.stats = stats
        network_config = {k: v for k, v in model_config.items()
                          if k not in (*self.inference_only, "max_agents", "history_target", "encoder_input_norm",
                                       "train_max_agents")}
        if model_config.get("encoder_input_norm"):
            network_config["feature_mean"] = self.extra["feature_mean"]
            network_config["feature_std"] = self.extra["feature_std"]
        self.model = self.network(max_agents=int(self.extra["max_agents"]), fut_scale=stats.scale("fut"),
                                  **self.network_extra(stats), **network_config)

    def network_extra(self, stats: transform.NormStats) -> dict[str, Any]:
        return {}

    def num_train_scenes(self) -> int:
        return int(len(self._train_sse))

    def train_batches(self, batch_size: int, rng: np.random.Generator, bucket: int = 0) -> Iterator[Any]:
        target = self.resolved.get("history_target", "noisy")
        cap = self.resolved.get("train_max_agents")
        for scenes in transform.scene_batches(self._train_sse, batch_size, rng, bucket):
            if cap:
                rows = transform.capped_slots(self._train_sse, scenes, int(cap), rng)
            else:
                rows = transform.scene_slots(self._train_sse, scenes)
            yield transform.make_batch(self._train_features, rows, self.stats, target).as_tensors()

    def batch_rows(self, batch: transform.FlowBatch) -> int:
        return batch.num_real_agents

    # ---------------------------------------------------------------- sampling
    def grid(self, solver: str | None = None, steps: int | None = None) -> list[float]:
        return time_grid(solver or self.resolved["solver"], int(steps or self.resolved["sampling_steps"]))

    def validation_predict(self, obs: Observation, k: int) -> Prediction:
        return self.predict(obs, k, solver="euler", steps=10)  # official per-epoch validation

    def predict(self, obs: Observation, k: int, *, solver: str | None = None, steps: int | None = None,
                with_history: bool | None = None) -> Prediction:
        """K candidates in world metres, scored by the last step's logits, best first."""
        model = self.require_model()
        model.eval()
        if k > model.num_queries:
            raise ValueError(f"{type(self).__name__} makes {model.num_queries} candidates; asked for K={k}")
        grid = self.grid(solver, steps)
        feats = transform.observation_features(obs)
        n = obs.num_agents
        trajectories = np.zeros((n, model.num_queries, PRED_LEN, 2), dtype=np.float32)
        scores = np.zeros((n, model.num_queries), dtype=np.float32)
        history = np.zeros((n, OBS_LEN, 2), dtype=np.float32) if self.wants_history(with_history) else None
        low, high = self.stats.pair("fut")
        with torch.inference_mode():
            for scenes in transform.size_sorted_batches(obs.seq_start_end, int(self.resolved["predict_batch_size"]),
                                                        self.resolved.get("predict_max_rows")):
                rows = transform.scene_slots(obs.seq_start_end, scenes)
                batch = transform.make_batch(feats, rows, None).as_tensors()
                out = self.sample_batch(batch, grid, history is not None)
                real = rows >= 0
                fut = transform.denormalize(out["future"].numpy(), low, high)  # [B, K, A, 24]
                fut = fut.transpose(0, 2, 1, 3)[real].reshape(-1, model.num_queries, PRED_LEN, 2)
                trajectories[rows[real]] = fut
                scores[rows[real]] = out["logits"].numpy().transpose(0, 2, 1)[real]
                if history is not None:
                    history[rows[real]] = out["history"].numpy()[real]
        world = transform.to_world(trajectories, feats.origin, feats.rot)
        order = np.argsort(-scores, axis=1, kind="stable")[:, :k]
        world = np.take_along_axis(world, order[:, :, None, None], axis=1)
        top_scores = np.take_along_axis(scores, order, axis=1)
        if history is not None:
            history = transform.to_world(history, np.zeros_like(feats.origin), feats.rot)
        return Prediction(world.astype(np.float64), top_scores.astype(np.float64),
                          None if history is None else history.astype(np.float64))

    def wants_history(self, with_history: bool | None) -> bool:
        return False

    def sample_batch(self, batch: transform.FlowBatch, grid: list[float], with_history: bool) -> dict[str, Any]:
        model = self.model
        noise = model.noise(batch.shape, PRED_LEN * 2, self.generator)
        future, logits = model.sample_future(batch, grid, noise)
        return {"future": future, "logits": logits}


FLOW_BUDGETS: dict[str, dict[str, Any]] = {
    # The published schedule (MoFlow README for ETH-UCY; BiFlow spec sections 4 and 9): LR 1e-4, batch 32, 150 epochs
    "paper": {"epochs": 150, "batch_size": 32, "lr": 1e-4, "weight_decay": 0.01, "warmup_frac": 0.05,
              "min_lr": 1e-6, "clip_norm": 1.0, "ema_decay": 0.995, "model": {}},
    # A short schedule for 2 CPU cores: 640 steps of 16 scenes, LR 1e-3 (warmup, cosine to
    # 1e-5), validation on a fixed subset of 128 val scenes; width 64, 2 scene-encoder
    # layers, 2 decoder blocks, no dropout, encoder inputs standardised with train-split
    # statistics. Measured on ETH-UCY-Hotel on a shared, loaded 2-core machine: MoFlow
    # 11 min, BiFlow 14 min (training + validation); test minADE@20 0.133 / 0.135 vs CV 0.186.
    "cpu": {"epochs": 8, "batch_size": 16, "lr": 1e-3, "weight_decay": 0.01, "warmup_frac": 0.05,
            "min_lr": 1e-5, "clip_norm": 1.0, "ema_decay": None, "max_steps_per_epoch": 80, "bucket": 20,
            "val_max_scenes": 128, "val_batch_size": 64,
            "model": {"d_model": 64, "encoder_scene_layers": 2, "decoder_blocks": 2, "dropout": 0.0,
                      "encoder_input_norm": True}},
    # A few steps of a tiny model, for the unit tests (the shared predictor checks).
    "test": {"epochs": 1, "batch_size": 4, "lr": 1e-3, "min_lr": 1e-5, "max_steps_per_epoch": 2,
             "val_max_scenes": 4, "ema_decay": None,
             "model": {"d_model": 32, "encoder_scene_layers": 1, "decoder_blocks": 1, "dropout": 0.0}},
}


class MoFlow(FlowPredictor):
    """MoFlow (Fu et al., CVPR 2025): one flow-matching future stream with 20 learned queries."""

    name: ClassVar[str] = "moflow"
    network: ClassVar[type[FlowNet]] = MoFlowNet
    budgets: ClassVar[dict[str, dict[str, Any]]] = FLOW_BUDGETS
