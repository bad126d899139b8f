"""What every policy shares: the batch layout, the latent queue and the loss interface.

A batch is a dict: ``obs`` -> {agentview_rgb, eye_in_hand_rgb: (B, T, 3, H, W) float in [0, 1];
joint_states (B, T, 7); gripper_states (B, T, 2)}, ``task_emb`` (B, text_dim), ``actions``
(B, T, 7). At rollout time observations come one step at a time, (B, 3, H, W) etc.
"""
from __future__ import annotations

import torch
from torch import nn

from ..gmm import gmm_nll, gmm_sample
from ..temporal import block_causal_mask

ACTION_DIM = 7


class LatentQueue:
    """The inference queue of encoder outputs (§2.13, §7.26).

    ``repeat_first`` (SPECI): the first step is stored T times; ``grow`` (baselines): the
    sequence grows from 1 to T. Either way only the last T latents are kept.
    """

    def __init__(self, length: int, padding: str):
        self.length, self.padding = length, padding
        self.items: list[torch.Tensor] = []

    def push(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, 1, ...) -> the window (B, t, ...), t <= T."""
        self.items.append(z)
        if len(self.items) < self.length and self.padding == "repeat_first":
            self.items.extend([z] * (self.length - 1))
        while len(self.items) > self.length:
            self.items.pop(0)
        return torch.cat(self.items, dim=1)

    def reset(self) -> None:
        self.items = []


def temporal_decode(pe: nn.Module, transformer: nn.Module, tokens: torch.Tensor) -> torch.Tensor:
    """PE + one block-causal transformer over (B, T, M, E) tokens; the language slot of each step."""
    B, T, M, E = tokens.shape
    x = tokens + pe(T)[None, :, None, :]
    x = transformer(x.reshape(B, T * M, E), block_causal_mask(T, M), None)
    return x.reshape(B, T, M, E)[:, :, 0]


def with_time_axis(obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """One control step's observations (B, ...) -> (B, 1, ...)."""
    return {k: v.unsqueeze(1) for k, v in obs.items()}


class PolicyBase(nn.Module):
    """forward(batch) -> GMM parameters over (B, T); loss(batch) -> (total, nll, aux)."""

    def head_params(self, batch: dict, train: bool):
        raise NotImplementedError

    def loss(self, batch: dict, train: bool = True):
        (means, stds, logits), aux = self.head_params(batch, train)
        nll = gmm_nll(means, stds, logits, batch["actions"])
        return nll + aux, nll, aux

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], task_emb: torch.Tensor,
            generator: torch.Generator | None = None) -> torch.Tensor:
        """One control step: (B, 7) actions sampled from the mixture at the newest step."""
        means, stds, logits = self.step_head_params(obs, task_emb)
        return gmm_sample(means, stds, logits, generator)
