"""The flow-matching core shared by MoFlow and BiFlow: flow math, `FlowNet`, `FlowPredictor`, budgets.

What the two models share (docs/predictors.md#shared-flow-core): a transformer context encoder over the
observed history, K = 20 learned query slots that start from ONE tied noise draw per agent
(so the K candidates are joint scene hypotheses from a single ODE integration), a fuser
that attends across K and across agents, a decoder of blocks [time adaLN, K-to-K
attention, (anchor FiLM), agent-to-agent attention], regression + classification heads
that predict the clean sample directly (`pred_data`), logit-normal(-0.5, 1.5) training
times, input scaling with sigma_data = 0.13, embedding drop with probability
sigmoid(20 (t - 0.5)) per scene, and the agent-wise winner-take-all loss in metres with a
cross-entropy on the winner. The layers are in `flow_layers.py`; a model file defines its
`FlowNet` subclass and its `FlowPredictor` subclass.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from egotraj_bench.predictors import transform
from egotraj_bench.predictors.flow_layers import mlp, sinusoidal
from egotraj_bench.predictors.torch_base import TorchPredictor
from egotraj_bench.predictors.training import converged
from torch import nn

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, Observation, SceneSet
from egotraj_bench.predictor import Prediction

SOLVERS = ("euler", "lin_poly")

# Decoder tokens (scenes x K x agents) per sampling pass: passes of ~1-2k tokens keep the FFN
# activations in cache and bound the memory of big batches (measured with the former tests/perf/flow_speed.py).
SAMPLE_CHUNK_TOKENS = 1280


# ----------------------------------------------------------------- flow matching
def logit_normal(n: int, mean: float, std: float, generator: torch.Generator | None = None,
                 device: torch.device | None = None) -> torch.Tensor:
    return torch.sigmoid(mean + std * torch.randn(n, generator=generator, device=device))


def scale_input(state: torch.Tensor, t: torch.Tensor, sigma_data: float) -> torch.Tensor:
    """s_t / sqrt(sigma_data^2 t^2 + (1 - t)^2), clipped to [1e-4, 1e4] (fm_in_scaling)."""
    t = t.reshape(-1, *([1] * (state.dim() - 1)))
    return state / torch.sqrt(sigma_data**2 * t**2 + (1 - t) ** 2).clamp(1e-4, 1e4)


def emb_drop_mask(t: torch.Tensor) -> torch.Tensor:
    """Per scene: drop the state embedding with probability sigmoid(20 (t - 0.5))."""
    return torch.rand(t.shape, device=t.device) < torch.sigmoid(20 * (t - 0.5))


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
    pred, logits = pred.float(), logits.float()  # float32 losses under bf16 autocast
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
            index = torch.arange(num_agents, device=q.device).clamp(max=self.max_agents - 1)
            q = q + self.agent_emb(index)[None]
        return q

    def noise(self, batch_shape: tuple[int, int], dim: int, generator: torch.Generator | None) -> torch.Tensor:
        """Start state [B, 1, A, dim] (tied over K) or [B, K, A, dim], drawn on the generator's
        device (the predictor's CPU one: the same noise on every device; move it yourself)."""
        b, a = batch_shape
        k = 1 if self.tied_noise else self.num_queries
        return torch.randn(b, k, a, dim, generator=generator)

    def train_times(self, b: int) -> torch.Tensor:
        return logit_normal(b, self.t_mean, self.t_std, device=self.k_emb.weight.device)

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
        """Scenes per sampling pass: about SAMPLE_CHUNK_TOKENS decoder tokens (K x agents each)
        at width 128, proportionally more at smaller widths (the same activation bytes per pass;
        at width 64 a 64-scene validation pass took 7.6 s with 2560 tokens and 9.5 s with 1280, on
        a loaded machine; a whole `cpu`-budget MoFlow job's validation 210 s instead of 224 s)."""
        tokens = SAMPLE_CHUNK_TOKENS * 128 // max(self.d, 1)
        return max(1, tokens // (self.num_queries * batch.shape[1]))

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
            tt = torch.full((b,), t, device=state.device)
            estimate, logits = self.future(ctx, scale_input(state, tt, self.sigma_data), tt)
            state = euler_update(state, estimate, t, t_next)
        return state, logits


# --------------------------------------------------------------------- predictors
class FlowPredictor(TorchPredictor):
    """Data handling, sampling and prediction shared by MoFlow and BiFlow."""

    network: ClassVar[type[FlowNet]]  # set by each model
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
        with torch.inference_mode(), self.autocast():
            for scenes in transform.size_sorted_batches(obs.seq_start_end, int(self.resolved["predict_batch_size"]),
                                                        self.resolved.get("predict_max_rows")):
                rows = transform.scene_slots(obs.seq_start_end, scenes)
                batch = self.to_device(transform.make_batch(feats, rows, None).as_tensors())
                out = {key: value.float().cpu()  # float32 whatever the precision
                       for key, value in self.sample_batch(batch, grid, history is not None).items()}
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
        noise = model.noise(batch.shape, PRED_LEN * 2, self.generator).to(self.device)
        future, logits = model.sample_future(batch, grid, noise)
        return {"future": future, "logits": logits}


FLOW_BUDGETS: dict[str, dict[str, Any]] = {
    # The published schedule (MoFlow README for ETH-UCY; docs/predictors.md#budgets): LR 1e-4, batch 32, 150 epochs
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
# Trained until validation stops improving (docs/predictors.md#budgets); `epochs` is the cap.
# The flows' cap is 80, not the 40 of the other models: at 40, 12 of their 28 leaderboard records
# were still improving (0.5-3.3% over their last 6 epochs); let go on, BiFlow stopped by patience
# at 43 and 52 (experiments/converged-schedule.md). The warm-up keeps its length (2.5% of 80 =
# 5% of 40 epochs, the same steps), so up to epoch 40 training is exactly what the cap of 40 gave.
FLOW_BUDGETS["cpu-converged"] = {**converged(FLOW_BUDGETS["cpu"], epochs=80), "warmup_frac": 0.025}
