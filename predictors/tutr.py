"""TUTR (Shi et al., ICCV 2023; docs/predictors.md#tutr), adapted to give K candidates per agent.

Global motion modes: K-means (seeded) over the 12-step futures of the training split, each
track translated to its last observed point and rotated so its first observed point lies
on +x (plus TUTR's shifted sub-windows and moving-average smoothing, per fold). Network:
one token per mode (history + mode -> Linear), a 2-block post-LN mode encoder whose
Linear(D->1) head scores the modes, and a social decoder (cross-attention from the mode
features to the embedded neighbour histories within 2 m) whose Linear(D->24) head
regresses the future. Training: soft-label cross-entropy over modes + SmoothL1 on the
closest mode's regression. Prediction: the top-K modes by score, decoded; scores are the
softmax probabilities of those modes (higher = more likely).

Adaptation (EgoTraj's "multi-modal output", docs/predictors.md#tutr): every agent row of a
scene, the ego included, is a focal agent; neighbours are the other rows of its scene, on
noisy (imputed) histories. `regression="best_of_k"` is an alternative: winner-takes-all over
the top-K decoded modes. Not reproduced: the eth fold's anisotropic x1.9 / x0.4 scaling
and the test-set checkpoint choice (docs/predictors.md#tutr); we select on val.
"""

from __future__ import annotations

import hashlib
import io
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import scipy
import torch
import torch.nn.functional as F
from egotraj_bench.predictors.recurrent_common import (
    RowBatch,
    SceneNoise,
    SequencePredictor,
    apply_rotation,
    rotation,
)
from egotraj_bench.predictors.training import converged
from scipy.cluster.vq import kmeans2
from torch import nn

from egotraj_bench import settings
from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, SceneSet
from egotraj_bench.fileio import atomic_write_bytes

# Per-fold settings of the official configs (docs/predictors.md#tutr). Unknown folds use "default".
FOLD_MODES = {"eth": 50, "hotel": 90, "univ": 50, "zara1": 70, "zara2": 50, "sdd": 100, "default": 50}
FOLD_SMOOTH = {"zara1": 7, "sdd": 1, "default": 3}
FOLD_TRAINING = {  # lr, epochs, D
    "eth": (1e-4, 100, 128), "hotel": (1e-4, 100, 128), "univ": (1e-4, 100, 128),
    "zara1": (3e-4, 200, 64), "zara2": (5e-4, 200, 128),
}
REGRESSIONS = ("closest", "best_of_k")


def fold_of(benchmark: str | None) -> str:
    """The ETH-UCY fold of a benchmark id (`ETH-UCY-Hotel-v0` -> `hotel`), else `default`."""
    if not benchmark:
        return "default"
    parts = str(benchmark).split("-")
    name = parts[-2].lower() if len(parts) >= 2 else ""
    return name if name in FOLD_TRAINING else "default"


# ---------------------------------------------------------------------------- modes
def normalise_tracks(tracks: np.ndarray) -> np.ndarray:
    """Tracks [N, T, 2] about their step 7, rotated so step 0 lies on +x."""
    rel = tracks - tracks[:, OBS_LEN - 1 : OBS_LEN]
    theta = np.arctan2(rel[:, 0, 1], rel[:, 0, 0])
    c, s = np.cos(-theta), np.sin(-theta)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    return np.einsum("nij,ntj->nti", rot, rel)


def moving_average(future: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along time (edge-padded) of [N, 12, 2]."""
    if window <= 1:
        return future
    half = window // 2
    padded = np.concatenate([np.repeat(future[:, :1], half, 1), future, np.repeat(future[:, -1:], half, 1)], 1)
    kernel_sum = np.cumsum(np.concatenate([np.zeros_like(padded[:, :1]), padded], 1), axis=1)
    return (kernel_sum[:, window:] - kernel_sum[:, :-window]) / window


def motion_modes(history: np.ndarray, future: np.ndarray, num_modes: int, segments: bool,
                 smooth: int, seed: int, iterations: int) -> np.ndarray:
    """K-means centres [M, 12, 2] of normalised training futures (TUTR's global modes)."""
    tracks = np.concatenate([history, future], axis=1).astype(np.float64)
    pieces = [tracks]
    if segments:
        pieces = []
        for offset in range(6):
            part = tracks[:, offset : offset + 14]
            pieces.append(np.concatenate([np.repeat(part[:, :1], 6, axis=1), part], axis=1))
    futures = moving_average(normalise_tracks(np.concatenate(pieces))[:, OBS_LEN:], smooth)
    data = futures.reshape(len(futures), -1)
    count = min(num_modes, len(data))
    centres, _ = kmeans2(data, count, iter=iterations, minit="++", seed=np.random.default_rng(seed))
    return centres.reshape(count, PRED_LEN, 2).astype(np.float32)


def memoised_motion_modes(history: np.ndarray, future: np.ndarray, num_modes: int, segments: bool,
                          smooth: int, seed: int, iterations: int) -> np.ndarray:
    """`motion_modes`, computed once per training split and settings. Every seed and budget of
    a benchmark clusters the same futures with the same seeded K-means (16% of a TUTR job's
    wall time), so the centres are kept under the cache (`tutr-modes/`), keyed by the arrays'
    bytes, the settings, the numpy/scipy versions and this file's source (edited clustering code
    never reads old centres); an unreadable file is recomputed."""
    history, future = np.ascontiguousarray(history), np.ascontiguousarray(future)
    digest = hashlib.sha256(Path(__file__).read_bytes())
    for array in (history, future):
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    digest.update(repr((num_modes, segments, smooth, seed, iterations, np.__version__, scipy.__version__)).encode())
    path = settings.cache_root() / "tutr-modes" / f"{digest.hexdigest()}.npy"
    try:
        centres = np.load(path, allow_pickle=False)
        if centres.dtype == np.float32 and centres.ndim == 3 and centres.shape[1:] == (PRED_LEN, 2):
            return centres
    except (OSError, ValueError, EOFError):
        pass  # missing or damaged: recompute
    centres = motion_modes(history, future, num_modes, segments, smooth, seed, iterations)
    buffer = io.BytesIO()
    np.save(buffer, centres, allow_pickle=False)
    atomic_write_bytes(path, buffer.getvalue())
    return centres


# ---------------------------------------------------------------------------- layers
class UnbiasedLayerNorm(nn.Module):
    """TUTR's LayerNorm: a (x - mean) / (unbiased std + eps) + b, eps 1e-6."""

    def __init__(self, size: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(size))
        self.bias = nn.Parameter(torch.zeros(size))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.weight * (x - x.mean(-1, keepdim=True)) / (x.std(-1, keepdim=True) + self.eps) + self.bias


class Attention(nn.Module):
    """Multi-head attention; `mlp_qk` gives the social decoder's 2-layer q and k projections."""

    def __init__(self, d: int, heads: int, dropout: float, mlp_qk: bool = False):
        super().__init__()
        if d % heads:
            raise ValueError(f"hidden size {d} is not divisible by {heads} heads")
        self.heads = heads

        def proj(two_layer: bool) -> nn.Module:
            return nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d)) if two_layer else nn.Linear(d, d)

        self.q, self.k, self.v, self.out = proj(mlp_qk), proj(mlp_qk), nn.Linear(d, d), nn.Linear(d, d)
        self.dropout = nn.Dropout(dropout)

    def forward(self, query: torch.Tensor, memory: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        b, lq, d = query.shape
        lk, dh = memory.shape[1], d // self.heads

        def split(x: torch.Tensor, length: int) -> torch.Tensor:
            return x.reshape(b, length, self.heads, dh).transpose(1, 2)

        q, k, v = split(self.q(query), lq), split(self.k(memory), lk), split(self.v(memory), lk)
        scores = q @ k.transpose(-1, -2) / math.sqrt(dh)
        if key_mask is not None:
            scores = scores.masked_fill(~key_mask[:, None, None, :], -1e9)
        weights = self.dropout(torch.softmax(scores, dim=-1))
        return self.out((weights @ v).transpose(1, 2).reshape(b, lq, d))


class Block(nn.Module):
    """Post-LN transformer block: attention then a ReLU FFN of width 2D, each + residual + LN."""

    def __init__(self, d: int, heads: int, dropout: float, cross: bool):
        super().__init__()
        self.attention = Attention(d, heads, dropout, mlp_qk=cross)
        self.ffn = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Dropout(dropout), nn.Linear(2 * d, d))
        self.norm1, self.norm2 = UnbiasedLayerNorm(d), UnbiasedLayerNorm(d)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, memory: torch.Tensor | None = None,
                key_mask: torch.Tensor | None = None) -> torch.Tensor:
        memory = x if memory is None else memory
        x = self.norm1(x + self.dropout(self.attention(x, memory, key_mask)))
        return self.norm2(x + self.dropout(self.ffn(x)))


# ----------------------------------------------------------------------------- model
class TUTRNet(nn.Module):
    """Mode encoder + social decoder over the agent rows of scenes."""

    def __init__(self, config: dict[str, Any], modes: np.ndarray):
        super().__init__()
        if config["regression"] not in REGRESSIONS:
            raise ValueError(f"regression must be one of {REGRESSIONS}, got {config['regression']!r}")
        self.config = dict(config)
        d, heads, dropout = int(config["hidden"]), int(config["heads"]), float(config["dropout"])
        self.register_buffer("modes", torch.as_tensor(modes, dtype=torch.float32), persistent=False)
        self.token = nn.Linear(2 * OBS_LEN + 2 * PRED_LEN, d)
        self.encoder = nn.ModuleList(Block(d, heads, dropout, cross=False) for _ in range(int(config["layers"])))
        self.classify = nn.Linear(d, 1)
        self.neighbour = nn.Linear(2 * OBS_LEN, d)
        self.decoder = Block(d, heads, dropout, cross=True)
        self.regress = nn.Linear(d, 2 * PRED_LEN)

    def frames(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Origin (last observed) [N, 2] and rotation [N, 2, 2] putting step 0 on +x."""
        origin = history[:, -1]
        first = history[:, 0] - origin
        return origin, rotation(-torch.atan2(first[:, 1], first[:, 0]))

    def inputs(self, batch: RowBatch) -> dict[str, torch.Tensor]:
        history = batch.history
        origin, rot = self.frames(history)
        obs = apply_rotation(history - origin[:, None], rot)
        slots = batch.padded(history)[batch.scene]  # [N, A, 8, 2]: every row of the scene
        present = batch.agent_mask[batch.scene]
        dist = (slots - history[:, None]).norm(dim=-1).mean(-1)
        near = present & (dist < float(self.config["dist_threshold"]))
        neighbours = apply_rotation(slots - origin[:, None, None], rot)
        out = {"origin": origin, "rot": rot, "obs": obs, "neighbours": neighbours, "near": near}
        if batch.future is not None:
            out["future"] = apply_rotation(batch.future - origin[:, None], rot)
        return out

    def encode(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mode features [N, M, D] and scores [N, M]."""
        n, m = obs.shape[0], self.modes.shape[0]
        tokens = torch.cat([obs.reshape(n, 1, -1).expand(n, m, 2 * OBS_LEN),
                            self.modes.reshape(1, m, -1).expand(n, m, 2 * PRED_LEN)], dim=-1)
        x = self.token(tokens)
        for block in self.encoder:
            x = block(x)
        return x, self.classify(x).squeeze(-1)

    def regress_modes(self, features: torch.Tensor, neighbours: torch.Tensor, near: torch.Tensor) -> torch.Tensor:
        """Futures [N, Q, 12, 2] (normalised frame) from Q mode features [N, Q, D]."""
        memory = self.neighbour(neighbours.reshape(neighbours.shape[0], neighbours.shape[1], -1))
        out = self.regress(self.decoder(features, memory, near))
        return out.reshape(out.shape[0], out.shape[1], PRED_LEN, 2)

    def loss(self, batch: RowBatch) -> tuple[torch.Tensor, dict[str, float]]:
        x = self.inputs(batch)
        n = batch.num_rows
        scale = 1.0 + float(self.config["scale_std"]) * torch.randn(n, 1, 1, device=batch.history.device)
        obs, future, neighbours = x["obs"] * scale, x["future"] * scale, x["neighbours"] * scale[:, :, :, None]
        features, scores = self.encode(obs)
        dist = (future.reshape(n, 1, -1) - self.modes.reshape(1, -1, 2 * PRED_LEN)).norm(dim=-1)
        soft = torch.softmax(-dist, dim=-1)
        cls = -(soft * torch.log_softmax(scores, dim=-1)).sum(-1).mean()
        if self.config["regression"] == "closest":
            chosen = dist.argmin(dim=-1)[:, None]
        else:
            chosen = scores.topk(min(int(self.config["best_of"]), scores.shape[1]), dim=-1).indices
        picked = features.gather(1, chosen[..., None].expand(-1, -1, features.shape[-1]))
        pred = self.regress_modes(picked, neighbours, x["near"])
        reg = F.smooth_l1_loss(pred, future[:, None].expand_as(pred), reduction="none").mean((-1, -2))
        reg = reg.min(dim=1).values.mean()
        return reg + cls, {"reg": float(reg.detach()), "cls": float(cls.detach())}

    def sample(self, batch: RowBatch, k: int, noise: SceneNoise | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.inputs(batch)
        features, scores = self.encode(x["obs"])
        probs = torch.softmax(scores, dim=-1)
        m = probs.shape[1]
        top = probs.topk(min(k, m), dim=-1)
        index, chosen = top.indices, top.values
        if k > m:  # more candidates than modes: cycle through them again, each cycle ranked lower
            reps = -(-k // m)
            index = index.repeat(1, reps)[:, :k]
            # probabilities lie in [0, 1], so cycle r in [-2r, 1-2r] sits strictly below cycle r-1
            chosen = torch.cat([chosen - 2.0 * r for r in range(reps)], dim=1)[:, :k]
        picked = features.gather(1, index[..., None].expand(-1, -1, features.shape[-1]))
        local = self.regress_modes(picked, x["neighbours"], x["near"])
        world = torch.einsum("nji,nktj->nkti", x["rot"], local) + x["origin"][:, None, None]
        return world, chosen


class TUTR(SequencePredictor):
    """TUTR with every agent of a scene as a focal agent; K = top-K motion modes."""

    name: ClassVar[str] = "tutr"
    predict_rows: ClassVar[int] = 256
    default_config: ClassVar[dict[str, Any]] = {
        "hidden": None,  # D; None: the fold's official value (64 for zara1, else 128)
        "heads": 4, "layers": 2, "dropout": 0.1,
        "num_modes": None,  # None: the fold's official n_clusters (hotel 90, zara1 70, else 50)
        "smooth_window": None,  # None: 3 (7 for zara1)
        "segments": None,  # None: TUTR's shifted sub-windows on every fold but eth
        "kmeans_seed": 1, "kmeans_iter": 50,
        "dist_threshold": 2.0, "scale_std": 0.05,
        "regression": "closest", "best_of": 20,
        "rotate_augment": False,
    }
    budgets: ClassVar[dict[str, dict[str, Any]]] = {
        # Adam (AdamW with no decay), constant LR, batch of ~128 agents (16 scenes here);
        # lr / epochs / D follow the fold (`budget_settings`).
        "paper": {"epochs": 100, "batch_size": 16, "lr": 1e-4, "min_lr": 1e-4, "weight_decay": 0.0,
                  "warmup_frac": 0.0, "warmup_start_factor": 1.0, "clip_norm": None, "ema_decay": None},
        "cpu": {"epochs": 10, "batch_size": 8, "lr": 1e-3, "min_lr": 1e-5, "weight_decay": 0.0,
                "warmup_frac": 0.03, "clip_norm": 10.0, "ema_decay": None, "max_steps_per_epoch": 150,
                "val_max_scenes": 300, "model": {"hidden": 64, "rotate_augment": True}},
        "test": {"epochs": 2, "batch_size": 4, "lr": 1e-3, "min_lr": 1e-5, "max_steps_per_epoch": 2,
                 "val_max_scenes": 4, "ema_decay": None,
                 "model": {"hidden": 16, "num_modes": 24, "kmeans_iter": 5}},
    }
    budgets["cpu-converged"] = converged(budgets["cpu"])  # docs/predictors.md#budgets

    def __init__(self, **config: Any):
        super().__init__(**config)
        self.fold = "default"

    def fit(self, train: SceneSet, val: SceneSet | None = None, **kwargs: Any) -> TUTR:
        self.fold = fold_of(train.provenance.get("benchmark"))
        return super().fit(train, val, **kwargs)

    def budget_settings(self, budget: str) -> dict[str, Any]:
        settings = dict(super().budget_settings(budget))
        if budget == "paper" and self.fold in FOLD_TRAINING:
            lr, epochs, d = FOLD_TRAINING[self.fold]
            settings.update(lr=lr, min_lr=lr, epochs=epochs, model={**settings.get("model", {}), "hidden": d})
        return settings

    def model_config(self, budget: str | None = None) -> dict[str, Any]:
        config = super().model_config(budget)
        fold = self.fold
        if config["hidden"] is None:
            config["hidden"] = FOLD_TRAINING.get(fold, (0, 0, 128))[2]
        if config["num_modes"] is None:
            config["num_modes"] = FOLD_MODES.get(fold, FOLD_MODES["default"])
        if config["smooth_window"] is None:
            config["smooth_window"] = FOLD_SMOOTH.get(fold, FOLD_SMOOTH["default"])
        if config["segments"] is None:
            config["segments"] = fold != "eth"
        return config

    def make_model(self, train: SceneSet | None, config: dict[str, Any]) -> nn.Module:
        if train is not None:
            self.extra["modes"] = memoised_motion_modes(
                np.asarray(train.history), np.asarray(train.future), int(config["num_modes"]),
                bool(config["segments"]), int(config["smooth_window"]), int(config["kmeans_seed"]),
                int(config["kmeans_iter"]))
            self.extra["fold"] = self.fold
        return TUTRNet(config, np.asarray(self.extra["modes"]))
