"""ResNet-T baseline (LIBERO's BCTransformerPolicy as in the SPECI fork; reference_spec.md §3.1).

The same perception as SPECI, one plain temporal transformer (no codebook, no mode
approximation), the language-slot token of every step into the GMM head. The inference queue
grows from 1 to T (no padding), as in the code. Depth is ``resnet_t_layers`` (fork: 8).
"""
from __future__ import annotations

import torch

from ..config import ResolvedConfig
from ..decoders import ActionDecoder
from ..gmm import GMMHead
from ..perception import add_perception, spatial_encode
from ..temporal import SinusoidalPositionEncoding
from .common import ACTION_DIM, LatentQueue, PolicyBase, temporal_decode, with_time_axis


class ResnetTPolicy(PolicyBase):
    def __init__(self, cfg: ResolvedConfig, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.cfg = cfg
        s = cfg.size
        add_perception(self, cfg, s.embed_size)
        self.temporal_position_encoding_fn = SinusoidalPositionEncoding(s.embed_size)
        self.temporal_transformer = ActionDecoder(cfg, None, num_layers=s.resnet_t_layers)
        self.policy_head = GMMHead(s.embed_size, ACTION_DIM, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)
        self.queue = LatentQueue(s.seq_len, "grow")

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        return temporal_decode(self.temporal_position_encoding_fn, self.temporal_transformer, tokens)

    def head_params(self, batch: dict, train: bool):
        h = self.decode(spatial_encode(self, batch["obs"], batch["task_emb"]))
        return self.policy_head(h), h.new_zeros(())

    def step_head_params(self, obs: dict, task_emb: torch.Tensor):
        window = self.queue.push(spatial_encode(self, with_time_axis(obs), task_emb))
        return self.policy_head(self.decode(window)[:, -1])

    def reset(self) -> None:
        self.queue.reset()
