"""ResNet-RNN baseline (LIBERO's BCRNNPolicy; reference_spec.md §3.2).

Per camera a FiLM ResNet encoder to ``rnn_image_dim`` features, the raw proprio (7 + 2), a
Linear of the text embedding to ``rnn_lang_dim``; concatenated [agentview, eye, proprio, lang]
into a 2-layer LSTM from zero state, then the GMM head on every step. At rollout the code
restarts the LSTM at every control step and feeds only the current frame (§7.28); with
``rnn_stateful_eval`` the state is carried over instead.
"""
from __future__ import annotations

import torch
from torch import nn

from ..config import ResolvedConfig
from ..gmm import GMMHead
from ..perception import CAMERAS, LanguageEncoder, ResnetEncoder
from .common import ACTION_DIM, PolicyBase, with_time_axis


class ResnetRnnPolicy(PolicyBase):
    def __init__(self, cfg: ResolvedConfig, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.cfg = cfg
        s = cfg.size
        self.encoders = nn.ModuleList(
            [ResnetEncoder(s.image_size, s.resnet_width, s.text_dim, s.rnn_image_dim) for _ in CAMERAS])
        self.language_encoder = LanguageEncoder(s.text_dim, s.rnn_lang_dim)
        rnn_in = len(CAMERAS) * s.rnn_image_dim + 9 + s.rnn_lang_dim
        self.rnn = nn.LSTM(rnn_in, s.rnn_hidden, s.rnn_layers, batch_first=True)
        self.policy_head = GMMHead(s.rnn_hidden, ACTION_DIM, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)
        self.state: tuple[torch.Tensor, torch.Tensor] | None = None

    def features(self, obs: dict, task_emb: torch.Tensor) -> torch.Tensor:
        B, T = obs["joint_states"].shape[:2]
        lang = task_emb.reshape(B, 1, -1).expand(-1, T, -1).reshape(B * T, -1)
        parts = []
        for enc, cam in zip(self.encoders, CAMERAS):
            x = obs[cam]
            parts.append(enc(x.reshape(B * T, *x.shape[2:]), lang).reshape(B, T, -1))
        parts += [obs["joint_states"], obs["gripper_states"]]
        parts.append(self.language_encoder(task_emb)[:, None, :].expand(-1, T, -1))
        return torch.cat(parts, dim=-1)

    def head_params(self, batch: dict, train: bool):
        out, _ = self.rnn(self.features(batch["obs"], batch["task_emb"]))   # zero initial state
        return self.policy_head(out), out.new_zeros(())

    def step_head_params(self, obs: dict, task_emb: torch.Tensor):
        x = self.features(with_time_axis(obs), task_emb)
        state = self.state if self.cfg.switches.rnn_stateful_eval else None
        out, new_state = self.rnn(x, state)
        if self.cfg.switches.rnn_stateful_eval:
            self.state = new_state
        return self.policy_head(out[:, -1])

    def reset(self) -> None:
        self.state = None
