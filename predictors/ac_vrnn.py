"""A-VRNN / AC-VRNN: the VRNN of `egotraj_bench.predictors.vrnn` plus graph-attention refinement (docs/predictors.md#ac-vrnn).

Default (`belief_maps=False`) is what T2FPV and EgoTraj ran as "AC-VRNN" (T2FPV's
`TrajPredEgoAVRNN`): after every GRU update the top hidden layer becomes
Linear([h_top, GAT(h_top)]), a dense 4-head graph attention over the agents of the same
scene. T2FPV's adjacency exp(-d / 1.2) is only used as a mask (A > 0), so every agent
attends to every agent of its scene; we use that mask directly. At prediction time the K
samples are separate copies of each scene.

`belief_maps=True` adds the "C" of the original AC-VRNN (Bertugli et al.): a local 5x5 map
of next-step transitions per grid cell, counted on the training split, embedded (25->64)
and fed to posterior, prior and decoder; a KL between the map implied by decoded prior
samples (soft-assigned to the 25 cells) and the stored map is added to the loss. The maps
are world-coordinate statistics of the training locations, so they only carry information
when test scenes share those locations (not in leave-one-location-out ETH-UCY folds).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from egotraj_bench.predictors.recurrent_common import RowBatch
from egotraj_bench.predictors.training import converged
from egotraj_bench.predictors.vrnn import VRNN, VRNN_BUDGETS, VRNNNet
from torch import nn

from egotraj_bench.data.scenes import SceneSet

MAP_SIDE = 5  # cells per side of a local belief map
MAX_MAP_CELLS = 4_000_000  # refuse grids larger than this (coordinates far apart)

AVRNN_BUDGETS: dict[str, dict[str, Any]] = {
    "paper": VRNN_BUDGETS["paper"],  # T2FPV: same optimiser and LR (1e-5) as VRNN
    "cpu": {**VRNN_BUDGETS["cpu"], "epochs": 6},  # the GAT runs on every rollout step
    "test": {**VRNN_BUDGETS["test"],
             "model": {**VRNN_BUDGETS["test"]["model"], "gat_hidden": 2, "gat_heads": 2}},
}
AVRNN_BUDGETS["cpu-converged"] = converged(AVRNN_BUDGETS["cpu"])  # docs/predictors.md#budgets


class GraphAttention(nn.Module):
    """One dense GAT head (Velickovic et al.): additive attention, LeakyReLU, masked softmax."""

    def __init__(self, in_features: int, out_features: int, alpha: float):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(in_features, out_features))
        self.attention = nn.Parameter(torch.empty(2 * out_features, 1))
        nn.init.xavier_uniform_(self.weight, gain=1.414)
        nn.init.xavier_uniform_(self.attention, gain=1.414)
        self.alpha = alpha

    def forward(self, x: torch.Tensor, pair_mask: torch.Tensor) -> torch.Tensor:
        wh = x @ self.weight  # [B, A, F]
        f = wh.shape[-1]
        scores = wh @ self.attention[:f] + (wh @ self.attention[f:]).transpose(1, 2)  # [B, A, A]
        scores = F.leaky_relu(scores, self.alpha).masked_fill(~pair_mask, -1e9)
        weights = torch.softmax(scores, dim=-1) * pair_mask  # padded rows attend to nothing
        return weights @ wh


class SceneGAT(nn.Module):
    """T2FPV's GAT: heads concatenated + ELU, an output attention layer, BatchNorm, tanh."""

    def __init__(self, features: int, hidden: int, heads: int, alpha: float):
        super().__init__()
        self.heads = nn.ModuleList(GraphAttention(features, hidden, alpha) for _ in range(heads))
        self.output = GraphAttention(hidden * heads, features, alpha)
        self.norm = nn.BatchNorm1d(features)

    def forward(self, x: torch.Tensor, agent_mask: torch.Tensor) -> torch.Tensor:
        pair = agent_mask[:, :, None] & agent_mask[:, None, :]
        hidden = F.elu(torch.cat([head(x, pair) for head in self.heads], dim=-1))
        out = self.output(hidden, pair)
        real = out[agent_mask]
        # BatchNorm needs two nodes to take batch statistics; fall back to the running ones.
        use_batch = self.training and real.shape[0] > 1
        real = F.batch_norm(real, self.norm.running_mean, self.norm.running_var, self.norm.weight,
                            self.norm.bias, use_batch, self.norm.momentum, self.norm.eps)
        result = out.new_zeros(out.shape)
        result[agent_mask] = torch.tanh(real)
        return result


# ------------------------------------------------------------------------- belief maps
def build_belief_grid(positions: np.ndarray, cell: float, smoothing: float) -> dict[str, np.ndarray]:
    """Counts of next-step cell offsets (-2..2)^2 per grid cell, from clean tracks [N, T, 2]."""
    points = positions[:, :-1].reshape(-1, 2)
    steps = (positions[:, 1:] - positions[:, :-1]).reshape(-1, 2)
    origin = points.min(axis=0) - cell
    shape = np.floor((points.max(axis=0) + cell - origin) / cell).astype(np.int64) + 1
    if int(np.prod(shape)) > MAX_MAP_CELLS:
        raise ValueError(f"belief-map grid of {shape.tolist()} cells is too large; raise map_cell")
    index = np.floor((points - origin) / cell).astype(np.int64)
    half = MAP_SIDE // 2
    offset = np.clip(np.round(steps / cell).astype(np.int64), -half, half) + half
    grid = np.full((shape[0], shape[1], MAP_SIDE * MAP_SIDE), smoothing, np.float64)
    np.add.at(grid, (index[:, 0], index[:, 1], offset[:, 0] * MAP_SIDE + offset[:, 1]), 1.0)
    grid /= grid.sum(axis=-1, keepdims=True)
    return {"belief_grid": grid.astype(np.float32), "belief_origin": origin.astype(np.float32),
            "belief_cell": np.float32(cell)}


class ACVRNNNet(VRNNNet):
    """VRNN + scene GAT refinement of the top hidden layer (+ optional belief maps)."""

    def __init__(self, config: dict[str, Any], maps: dict[str, np.ndarray] | None = None):
        use_maps = bool(config["belief_maps"])
        map_dim = int(config["map_embedding"]) if use_maps else 0
        super().__init__(config, context_dim=map_dim)
        h = int(config["hidden"])
        self.gat = SceneGAT(h, int(config["gat_hidden"]), int(config["gat_heads"]), float(config["gat_alpha"]))
        self.fuse = nn.Linear(2 * h, h)
        self.use_maps = use_maps
        if use_maps:
            if maps is None:
                raise ValueError("belief_maps=True needs maps built from a training split")
            self.map_embed = nn.Linear(MAP_SIDE * MAP_SIDE, map_dim)
            self.register_buffer("grid", torch.as_tensor(maps["belief_grid"]), persistent=False)
            self.register_buffer("grid_origin", torch.as_tensor(maps["belief_origin"]), persistent=False)
            self.cell = float(maps["belief_cell"])
            half = MAP_SIDE // 2
            cells = torch.arange(-half, half + 1, dtype=torch.float32) * self.cell
            self.register_buffer("offsets", torch.stack(torch.meshgrid(cells, cells, indexing="ij"), -1)
                                 .reshape(-1, 2), persistent=False)
            self._last_map: torch.Tensor | None = None

    # --------------------------------------------------------------- refinement
    def refine(self, h: torch.Tensor, batch: RowBatch, copies: int) -> torch.Tensor:
        top = h[-1]
        size = top.shape[-1]
        s, a = batch.agent_mask.shape
        slots = batch.padded(top.reshape(-1, copies, size))  # [S, A, C, H]
        nodes = slots.permute(0, 2, 1, 3).reshape(s * copies, a, size)
        mask = batch.agent_mask[:, None, :].expand(s, copies, a).reshape(s * copies, a)
        graph = self.gat(nodes, mask).reshape(s, copies, a, size).permute(0, 2, 1, 3)
        graph = batch.unpadded(graph).reshape(-1, size)
        new_top = self.fuse(torch.cat([top, graph], dim=-1))
        return torch.cat([h[:-1], new_top[None]], dim=0)

    # -------------------------------------------------------------- belief maps
    def local_maps(self, positions: torch.Tensor) -> torch.Tensor:
        """The stored 25-cell transition map at each position [M, 2] (uniform off the grid)."""
        index = torch.floor((positions - self.grid_origin) / self.cell).long()
        inside = (index >= 0).all(-1) & (index[:, 0] < self.grid.shape[0]) & (index[:, 1] < self.grid.shape[1])
        maps = positions.new_full((positions.shape[0], MAP_SIDE * MAP_SIDE), 1.0 / (MAP_SIDE * MAP_SIDE))
        if inside.any():
            maps[inside] = self.grid[index[inside, 0], index[inside, 1]]
        return maps

    def context(self, positions: torch.Tensor, batch: RowBatch, copies: int) -> torch.Tensor | None:
        if not self.use_maps:
            return None
        maps = self.local_maps(positions)
        self._last_map = maps
        return self.map_embed(maps)

    def step_loss(self, prior: torch.Tensor, top: torch.Tensor, ctx: torch.Tensor | None,
                  dec_logvar: torch.Tensor, batch: RowBatch) -> torch.Tensor | None:
        if not self.use_maps:
            return None
        samples = int(self.config["map_samples"])
        mu_p, logvar_p = prior.chunk(2, dim=-1)
        eps = torch.randn((samples,) + tuple(mu_p.shape), device=mu_p.device)
        z = (mu_p + torch.exp(0.5 * logvar_p) * eps).reshape(-1, mu_p.shape[-1])
        rep = top.repeat(samples, 1)
        ctx_rep = ctx.repeat(samples, 1)
        delta = self.decoder(torch.cat([self.phi_z(z), rep, ctx_rep], dim=-1))[:, :2]
        sq = ((delta[:, None, :] - self.offsets[None]) ** 2).sum(-1) / (2.0 * (0.5 * self.cell) ** 2)
        implied = torch.softmax(-sq, dim=-1).reshape(samples, -1, MAP_SIDE * MAP_SIDE).mean(0)
        target = self._last_map
        kl = (target * (target.clamp_min(1e-8).log() - implied.clamp_min(1e-8).log())).sum(-1).mean()
        weight = self.config["map_weight"]
        scale = 100.0 * float(weight) if weight is not None else float(dec_logvar.detach().exp().mean())
        return scale * kl


class ACVRNN(VRNN):
    """T2FPV's A-VRNN (VRNN + scene GAT); `belief_maps=True` for the original AC-VRNN maps."""

    name: ClassVar[str] = "ac-vrnn"
    default_config: ClassVar[dict[str, Any]] = {
        **VRNN.default_config,
        "gat_hidden": 8, "gat_heads": 4, "gat_alpha": 0.2,
        "belief_maps": False, "map_cell": 0.25, "map_smoothing": 1.0, "map_embedding": 64,
        "map_samples": 100, "map_weight": None,  # None: weight by the mean decoder variance
    }
    budgets: ClassVar[dict[str, dict[str, Any]]] = AVRNN_BUDGETS

    def make_model(self, train: SceneSet | None, config: dict[str, Any]) -> torch.nn.Module:
        maps = None
        if config["belief_maps"]:
            if train is not None:
                tracks = np.concatenate([train.past, train.future], axis=1).astype(np.float64)
                built = build_belief_grid(tracks, float(config["map_cell"]), float(config["map_smoothing"]))
                self.extra.update(built)
            maps = {k: np.asarray(self.extra[k]) for k in ("belief_grid", "belief_origin", "belief_cell")}
        return ACVRNNNet(config, maps)
