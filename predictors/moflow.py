"""MoFlow (Fu et al., CVPR 2025): one flow-matching future stream with 20 learned queries.

The flow core it shares with BiFlow is in `flow_common.py` and `flow_layers.py`.

How this MoFlow differs from the official ETH-UCY code (docs/predictors.md#moflow): the official decoder
re-reads the ORIGINAL query tokens in every block, so only the last block's attention
counts and the time adaLN output is thrown away. Here each block refines the running state
(the decoder BiFlow uses). The official ETH variant also has no padding mask (fixed A);
here every cross-agent attention masks padded agents and the loss averages real agents
per scene, so multi-agent scenes of any size batch correctly.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from egotraj_bench.predictors import transform
from egotraj_bench.predictors.flow_common import FLOW_BUDGETS, FlowNet, FlowPredictor, wta_loss
from egotraj_bench.predictors.flow_layers import ContextEncoder, FlowStream

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN


class MoFlowNet(FlowNet):
    """MoFlow: one future stream conditioned on the encoded history (docs/predictors.md#moflow, fixed decoder)."""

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


class MoFlow(FlowPredictor):
    """MoFlow (Fu et al., CVPR 2025): one flow-matching future stream with 20 learned queries."""

    name: ClassVar[str] = "moflow"
    network: ClassVar[type[FlowNet]] = MoFlowNet
    budgets: ClassVar[dict[str, dict[str, Any]]] = FLOW_BUDGETS
