"""GMM policy head and its NLL: paper Eq. (8)-(9); reference_spec.md §2.11.

share = Linear(E, H), ReLU, ..., Linear(H, H) (no activation after the last); means =
tanh(Linear), stds = softplus(Linear) + min_std, logits = Linear. The mixture of diagonal
Gaussians is written out (log-sum-exp over modes) instead of torch.distributions so each step
has a Rust counterpart; a test checks it against MixtureSameFamily.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class GMMHead(nn.Module):
    def __init__(self, in_dim: int, action_dim: int, hidden: int, num_layers: int, modes: int, min_std: float):
        super().__init__()
        layers: list[nn.Module] = []
        sizes = [in_dim] + [hidden] * num_layers
        for i in range(num_layers):
            layers += [nn.Linear(sizes[i], sizes[i + 1]), nn.ReLU()]
        layers += [nn.Linear(sizes[-2], sizes[-1])]
        self.share = nn.Sequential(*layers)
        self.mean_layer = nn.Linear(hidden, action_dim * modes)
        self.logstd_layer = nn.Linear(hidden, action_dim * modes)
        self.logits_layer = nn.Linear(hidden, modes)
        self.modes, self.action_dim, self.min_std = modes, action_dim, min_std

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x (..., E) -> means (..., K, A), stds (..., K, A), logits (..., K)."""
        h = self.share(x)
        shape = (*x.shape[:-1], self.modes, self.action_dim)
        means = torch.tanh(self.mean_layer(h)).reshape(shape)
        stds = (F.softplus(self.logstd_layer(h)) + self.min_std).reshape(shape)
        return means, stds, self.logits_layer(h)


def gmm_log_prob(means: torch.Tensor, stds: torch.Tensor, logits: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """log sum_k softmax(logits)_k N(a | mu_k, diag(std_k^2)), shape (...)."""
    z = (action[..., None, :] - means) / stds
    comp = (-0.5 * z * z - stds.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
    return torch.logsumexp(F.log_softmax(logits, dim=-1) + comp, dim=-1)


def gmm_nll(means, stds, logits, action) -> torch.Tensor:
    """Eq. (9): mean over every (batch, step) of -log p(a)."""
    return -gmm_log_prob(means, stds, logits, action).mean()


def gmm_sample(means, stds, logits, generator: torch.Generator | None = None) -> torch.Tensor:
    """A draw from the full mixture (pick a mode, then sample its Gaussian), as dist.sample()."""
    k = torch.multinomial(F.softmax(logits.reshape(-1, logits.shape[-1]), -1), 1, generator=generator)
    k = k.reshape(*logits.shape[:-1], 1, 1).expand(*logits.shape[:-1], 1, means.shape[-1])
    mu, sd = means.gather(-2, k).squeeze(-2), stds.gather(-2, k).squeeze(-2)
    return mu + sd * torch.randn(mu.shape, generator=generator)
