"""ViT-T baseline (LIBERO's BCViLTPolicy; reference_spec.md §3.3).

Spatial stage per step: patch tokens of both cameras (conv 7x7/2 + BN + ReLU, then an 8x8
patch conv + BN) with learned position and modality embeddings, a language token, and a
learned spatial token in front; a full-attention transformer; the spatial token, down-sampled,
summarises the step. Temporal stage: tokens [lang, spatial summary, joint, gripper] per step,
sinusoidal PE, a block-causal transformer, the language slot into the GMM head. The inference
queue grows from 1 to T.
"""
from __future__ import annotations

import torch
from torch import nn

from ..config import ResolvedConfig
from ..decoders import ActionDecoder
from ..gmm import GMMHead
from ..perception import CAMERAS, ExtraModalityTokens, LanguageEncoder
from ..temporal import SinusoidalPositionEncoding
from .common import ACTION_DIM, LatentQueue, PolicyBase, temporal_decode, with_time_axis

PATCH = 8


class PatchEncoder(nn.Module):
    def __init__(self, width: int, embed: int):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(3, width, 7, 2, 3, bias=False), nn.BatchNorm2d(width), nn.ReLU())
        self.proj = nn.Conv2d(width, embed, PATCH, PATCH)
        self.bn = nn.BatchNorm2d(embed)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) -> (N, patches, embed), patches in row-major order."""
        return self.bn(self.proj(self.conv(x))).flatten(2).transpose(1, 2)


class VitTPolicy(PolicyBase):
    def __init__(self, cfg: ResolvedConfig, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.cfg = cfg
        s = cfg.size
        Ep, Et = s.vit_patch_embed, s.vit_temporal_embed
        patches = (s.image_size // 2 // PATCH) ** 2
        self.encoders = nn.ModuleList([PatchEncoder(s.resnet_width, Ep) for _ in CAMERAS])
        self.language_encoder_spatial = LanguageEncoder(s.text_dim, Ep)
        self.spatial_token = nn.Parameter(torch.randn(1, 1, Ep))
        self.patch_pos_embed = nn.Parameter(torch.randn(1, patches * len(CAMERAS), Ep))
        self.modality_embed = nn.Parameter(torch.randn(1, len(CAMERAS) + 1, Ep))
        idx = [c for c in range(len(CAMERAS)) for _ in range(patches)] + [len(CAMERAS)]
        self.register_buffer("modality_idx", torch.tensor(idx), persistent=False)
        self.spatial_transformer = ActionDecoder(cfg, None, s.vit_spatial_layers, Ep, s.vit_spatial_heads,
                                                 s.vit_spatial_head_size, s.vit_spatial_mlp)
        self.spatial_down_sample = nn.Linear(Ep, Et)
        self.extra_encoder = ExtraModalityTokens(Et)
        self.language_encoder_temporal = LanguageEncoder(s.text_dim, Et)
        self.temporal_position_encoding_fn = SinusoidalPositionEncoding(Et)
        self.temporal_transformer = ActionDecoder(cfg, None, s.vit_temporal_layers, Et, s.vit_temporal_heads,
                                                  s.vit_temporal_head_size, s.vit_temporal_mlp)
        self.policy_head = GMMHead(Et, ACTION_DIM, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)
        self.queue = LatentQueue(s.seq_len, "grow")

    def encode(self, obs: dict, task_emb: torch.Tensor) -> torch.Tensor:
        """(B, T, 4, Et): [lang, spatial summary, joint, gripper] per step."""
        B, T = obs["joint_states"].shape[:2]
        patches = [enc(obs[c].reshape(B * T, *obs[c].shape[2:])) for enc, c in zip(self.encoders, CAMERAS)]
        x = torch.cat(patches, dim=1) + self.patch_pos_embed
        lang = self.language_encoder_spatial(task_emb)[:, None, :].expand(-1, T, -1).reshape(B * T, 1, -1)
        x = torch.cat([x, lang], dim=1) + self.modality_embed[:, self.modality_idx]
        x = torch.cat([self.spatial_token.expand(B * T, -1, -1), x], dim=1)
        summary = self.spatial_down_sample(self.spatial_transformer(x, None, None)[:, 0]).reshape(B, T, 1, -1)
        lang_t = self.language_encoder_temporal(task_emb).reshape(B, 1, 1, -1).expand(-1, T, -1, -1)
        return torch.cat([lang_t, summary, self.extra_encoder(obs)], dim=-2)

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        return temporal_decode(self.temporal_position_encoding_fn, self.temporal_transformer, tokens)

    def head_params(self, batch: dict, train: bool):
        h = self.decode(self.encode(batch["obs"], batch["task_emb"]))
        return self.policy_head(h), h.new_zeros(())

    def step_head_params(self, obs: dict, task_emb: torch.Tensor):
        window = self.queue.push(self.encode(with_time_axis(obs), task_emb))
        return self.policy_head(self.decode(window)[:, -1])

    def reset(self) -> None:
        self.queue.reset()
