"""VRNN baseline as T2FPV runs it (`TrajPredEgoVRNN`, docs/predictors.md#vrnn).

A variational RNN over the per-step displacements of the (imputed, possibly corrected)
noisy history. T2FPV trains it on the 8 history steps only (KL + Gaussian NLL) and
predicts by unrolling the prior 12 steps, K independent times from the same history state.
Switches around the published recipe: `noise` (`uniform` is T2FPV's U[0, 1)
reparameterisation quirk, `gaussian` the correct one), `future_loss` (`none` as
published; `teacher` also teacher-forces the clean future; `variety` adds a best-of-K ADE
loss on prior rollouts, the `v_loss` flag of the original AC-VRNN code) and `decode`
(`mean`, T2FPV; `sample` draws each step from the decoder Gaussian).

Budgets: `paper` is T2FPV's (uniform noise, history-only loss, AdamW 1e-5, 100 epochs).
`cpu` departs from it on purpose, because 1e-5 for ~1000 steps learns nothing: Gaussian
noise, LR 2e-3 with cosine decay, random scene rotations, u_0 left out of the NLL and the
`variety` loss over 10 rollouts (a history-only VRNN never sees a future, and with this
little training its prior rollouts stay far worse than constant velocity).

Scores: None. The K candidates are i.i.d. prior samples, so "the first K" is an unbiased
K-subset; we do not invent a likelihood ranking.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from egotraj_bench.predictors.recurrent_common import (
    RowBatch,
    SceneNoise,
    SequencePredictor,
    displacements,
    gaussian_kl,
    gaussian_nll,
    mlp,
    training_noise,
)
from egotraj_bench.predictors.training import converged
from torch import nn

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, SceneSet

FUTURE_LOSSES = ("none", "teacher", "variety")
DECODES = ("mean", "sample")

# T2FPV trains every model with a constant LR (no schedule): warm-up of one step at full LR
# and a cosine floor equal to the LR make the shared warmup+cosine schedule constant.
CONSTANT_LR = {"warmup_frac": 0.0, "warmup_start_factor": 1.0}

VRNN_BUDGETS: dict[str, dict[str, Any]] = {
    # T2FPV base_config_vrnn.json: AdamW 1e-5, 100 epochs, 32 ego-scenes, clip 10, seed 1.
    "paper": {"epochs": 100, "batch_size": 32, "lr": 1e-5, "min_lr": 1e-5, "weight_decay": 0.01,
              "clip_norm": 10.0, "ema_decay": None, **CONSTANT_LR,
              "model": {"noise": "uniform", "future_loss": "none"}},
    # 1200 steps of 8 scenes with a best-of-10 rollout loss (see the module docstring):
    # about 10 minutes per fold on 2 free cores.
    "cpu": {"epochs": 8, "batch_size": 8, "lr": 2e-3, "min_lr": 1e-5, "weight_decay": 0.01,
            "warmup_frac": 0.03, "clip_norm": 10.0, "ema_decay": None, "max_steps_per_epoch": 150,
            "val_max_scenes": 300, "model": {"future_loss": "variety", "variety_samples": 10,
                                             "rotate_augment": True, "nll_from_step": 1}},
    "test": {"epochs": 2, "batch_size": 4, "lr": 1e-3, "min_lr": 1e-5, "max_steps_per_epoch": 2,
             "val_max_scenes": 4, "ema_decay": None,
             "model": {"hidden": 16, "latent": 4, "mid": 8, "variety_samples": 3}},
}
VRNN_BUDGETS["cpu-converged"] = converged(VRNN_BUDGETS["cpu"])  # docs/predictors.md#budgets


class VRNNNet(nn.Module):
    """T2FPV's VRNN cell stack; `context` and `refine` are hooks for A-VRNN / AC-VRNN."""

    def __init__(self, config: dict[str, Any], context_dim: int = 0):
        super().__init__()
        if config["decode"] not in DECODES:
            raise ValueError(f"decode must be one of {DECODES}, got {config['decode']!r}")
        if config["future_loss"] not in FUTURE_LOSSES:
            raise ValueError(f"future_loss must be one of {FUTURE_LOSSES}, got {config['future_loss']!r}")
        self.config = dict(config)
        h, z, mid, c = int(config["hidden"]), int(config["latent"]), int(config["mid"]), context_dim
        self.latent = z
        self.phi_x = mlp([2, h, h])
        self.phi_z = mlp([z, h, h])
        self.posterior = mlp([2 * h + c, h, mid, 2 * z])
        self.prior = mlp([h + c, h, mid, 2 * z])
        self.decoder = mlp([2 * h + c, h, mid, 4])
        self.rnn = nn.GRU(2 * h, h, int(config["layers"]))

    # ---------------------------------------------------------------- hooks
    def context(self, positions: torch.Tensor, batch: RowBatch, copies: int) -> torch.Tensor | None:
        """Extra conditioning at the current positions [N * copies, 2] (none for VRNN)."""
        return None

    def refine(self, h: torch.Tensor, batch: RowBatch, copies: int) -> torch.Tensor:
        """Post-GRU hidden-state refinement (identity for VRNN; the GAT for A-VRNN)."""
        return h

    def step_loss(self, prior: torch.Tensor, top: torch.Tensor, ctx: torch.Tensor | None,
                  dec_logvar: torch.Tensor, batch: RowBatch) -> torch.Tensor | None:
        """An extra per-step training loss (AC-VRNN's belief-map KL); none here."""
        return None

    # -------------------------------------------------------------- helpers
    @staticmethod
    def _cat(*parts: torch.Tensor | None) -> torch.Tensor:
        return torch.cat([p for p in parts if p is not None], dim=-1)

    def initial_state(self, rows: int) -> torch.Tensor:
        return torch.zeros(self.rnn.num_layers, rows, self.rnn.hidden_size, device=self.rnn.weight_ih_l0.device)

    def observe(self, batch: RowBatch, positions: torch.Tensor, eps: torch.Tensor,
                with_loss: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Teacher-forced pass over `positions` [N, T, 2] with posterior samples from `eps`."""
        u = displacements(positions)
        h = self.initial_state(positions.shape[0])
        losses = {"kl": positions.new_zeros(()), "nll": positions.new_zeros(()), "map": positions.new_zeros(())}
        for t in range(positions.shape[1]):
            top = h[-1]
            ctx = self.context(positions[:, max(t - 1, 0)], batch, 1)
            fx = self.phi_x(u[:, t])
            mu_q, logvar_q = self.posterior(self._cat(fx, top, ctx)).chunk(2, dim=-1)
            z = mu_q + torch.exp(0.5 * logvar_q) * eps[:, t]
            fz = self.phi_z(z)
            if with_loss:
                prior = self.prior(self._cat(top, ctx))
                mu_p, logvar_p = prior.chunk(2, dim=-1)
                mu_x, logvar_x = self.decoder(self._cat(fz, top, ctx)).chunk(2, dim=-1)
                losses["kl"] = losses["kl"] + gaussian_kl(mu_q, logvar_q, mu_p, logvar_p).sum(-1).mean()
                if t >= int(self.config["nll_from_step"]):
                    losses["nll"] = losses["nll"] + gaussian_nll(u[:, t], mu_x, logvar_x).sum(-1).mean()
                extra = self.step_loss(prior, top, ctx, logvar_x, batch)
                if extra is not None:
                    losses["map"] = losses["map"] + extra
            _, h = self.rnn(torch.cat([fx, fz], dim=-1)[None], h)
            h = self.refine(h, batch, 1)
        return h, losses

    def rollout(self, h: torch.Tensor, last: torch.Tensor, eps: torch.Tensor, batch: RowBatch,
                eps_out: torch.Tensor | None = None) -> torch.Tensor:
        """K prior rollouts from the history state: eps [N, K, 12, z] -> positions [N, K, 12, 2].

        Each step is the decoder mean (T2FPV), or a draw from the decoder Gaussian when
        `eps_out` [N, K, 12, 2] (standard normal) is given (`decode="sample"`).
        """
        n, k = eps.shape[:2]
        h = h.repeat_interleave(k, dim=1)
        pos = last.repeat_interleave(k, dim=0)
        out = []
        for step in range(PRED_LEN):
            top = h[-1]
            ctx = self.context(pos, batch, k)
            mu_p, logvar_p = self.prior(self._cat(top, ctx)).chunk(2, dim=-1)
            z = mu_p + torch.exp(0.5 * logvar_p) * eps[:, :, step].reshape(n * k, -1)
            fz = self.phi_z(z)
            mu_x, logvar_x = self.decoder(self._cat(fz, top, ctx)).chunk(2, dim=-1)
            delta = mu_x
            if eps_out is not None:
                delta = mu_x + torch.exp(0.5 * logvar_x) * eps_out[:, :, step].reshape(n * k, 2)
            _, h = self.rnn(torch.cat([self.phi_x(delta), fz], dim=-1)[None], h)
            h = self.refine(h, batch, k)
            pos = pos + delta
            out.append(pos)
        return torch.stack(out, dim=1).reshape(n, k, PRED_LEN, 2)

    # ------------------------------------------------------------------ api
    def loss(self, batch: RowBatch) -> tuple[torch.Tensor, dict[str, float]]:
        mode = self.config["future_loss"]
        kind = self.config["noise"]
        positions = batch.history
        if mode == "teacher":
            positions = torch.cat([batch.history, batch.future], dim=1)
        eps = training_noise(kind, positions.new_zeros(positions.shape[0], positions.shape[1], self.latent))
        h, losses = self.observe(batch, positions, eps, with_loss=True)
        total = float(self.config["kl_weight"]) * losses["kl"] + losses["nll"] + losses["map"]
        parts = {k: float(v.detach()) for k, v in losses.items()}
        if mode == "variety":
            samples = int(self.config["variety_samples"])
            noise = training_noise(kind, positions.new_zeros(positions.shape[0], samples, PRED_LEN, self.latent))
            paths = self.rollout(h, batch.history[:, -1], noise, batch)
            ade = (paths - batch.future[:, None]).norm(dim=-1).mean(-1)  # [N, K]
            variety = ade.min(dim=1).values.mean()
            total = total + float(self.config["variety_weight"]) * variety
            parts["variety"] = float(variety.detach())
        return total, parts

    def sample(self, batch: RowBatch, k: int, noise: SceneNoise) -> tuple[torch.Tensor, None]:
        kind = self.config["noise"]
        eps_history = noise.draw(kind, OBS_LEN, self.latent)
        eps_future = noise.draw(kind, k, PRED_LEN, self.latent)
        eps_out = noise.draw("gaussian", k, PRED_LEN, 2) if self.config["decode"] == "sample" else None
        h, _ = self.observe(batch, batch.history, eps_history, with_loss=False)
        return self.rollout(h, batch.history[:, -1], eps_future, batch, eps_out), None


class VRNN(SequencePredictor):
    """T2FPV's VRNN baseline: K prior rollouts from the encoded noisy history."""

    name: ClassVar[str] = "vrnn"
    default_config: ClassVar[dict[str, Any]] = {
        "hidden": 96, "latent": 24, "mid": 64, "layers": 2,
        "noise": "gaussian",  # "uniform" reproduces T2FPV's rand_like reparameterisation
        "future_loss": "none", "variety_samples": 20, "variety_weight": 1.0,
        "decode": "mean",  # rollout step: decoder mean (T2FPV) or a draw from the decoder Gaussian
        "kl_weight": 1.0,  # beta (T2FPV: 1, no warm-up)
        "nll_from_step": 0,  # T2FPV scores u_0 = 0 too; 1 skips that degenerate target
        "rotate_augment": False,  # random rotation of each training scene
    }
    budgets: ClassVar[dict[str, dict[str, Any]]] = VRNN_BUDGETS

    def make_model(self, train: SceneSet | None, config: dict[str, Any]) -> nn.Module:
        return VRNNNet(config)
