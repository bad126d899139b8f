"""Temporal pieces shared by the decoders (reference_spec.md §2.5-2.7, §7.13).

* sinusoidal position encoding with base 10 (not 10000), [sin | cos] concatenated;
* the block-causal mask over T steps of M tokens;
* the prompt cross-attention mask over [prefix | tokens], as the code builds it (misaligned)
  or aligned;
* DropPath (stochastic depth) as the code's `drop_path`.
"""
from __future__ import annotations

import torch
from torch import nn


class SinusoidalPositionEncoding(nn.Module):
    """PE(t) = [sin(t f) | cos(t f)], f_i = 1 / 10^(2i/E). Key `inv_freq` is a buffer, as in the code."""

    def __init__(self, size: int, inv_freq_factor: float = 10.0):
        super().__init__()
        channels = size + size % 2
        inv_freq = 1.0 / (inv_freq_factor ** (torch.arange(0, channels, 2).float() / channels))
        self.register_buffer("inv_freq", inv_freq)

    def forward(self, T: int) -> torch.Tensor:
        pos = torch.arange(T, dtype=self.inv_freq.dtype, device=self.inv_freq.device)
        arg = pos[:, None] * self.inv_freq[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


def block_causal_mask(T: int, M: int) -> torch.Tensor:
    """(T*M, T*M) bool: token i sees token j iff floor(j/M) <= floor(i/M)."""
    t = torch.arange(T * M) // M
    return t[None, :] <= t[:, None]


def prompt_mask(T: int, M: int, prefixes: int, kind: str) -> torch.Tensor:
    """(T*M, prefixes + T*M) bool mask of the prompt attention over keys [prefix | tokens].

    ``misaligned`` (code, §2.7): built for 2*T*M columns with column j treated as time
    floor(j / 2M), whatever the real key layout; it only makes sense with one prefix per token.
    ``aligned``: per-token prefix n sits at time floor(n/M) like token n; a pooled prefix
    (``prefixes`` = 1) is visible to every query.
    """
    q_time = torch.arange(T * M) // M
    tok_time = q_time
    if kind == "misaligned":
        if prefixes != T * M:
            raise ValueError("the code's misaligned prompt mask needs one prefix per token (prefix = per_token)")
        col_time = torch.arange(2 * T * M) // (2 * M)
        return col_time[None, :] <= q_time[:, None]
    pre_time = torch.zeros(prefixes, dtype=torch.long) if prefixes == 1 else torch.arange(prefixes) // M
    col_time = torch.cat([pre_time, tok_time])
    return col_time[None, :] <= q_time[:, None]


def drop_path(x: torch.Tensor, p: float, training: bool, generator: torch.Generator | None = None) -> torch.Tensor:
    """Drop the whole residual branch per sample with probability p, rescale by 1/(1-p)."""
    if p == 0.0 or not training:
        return x
    keep = 1.0 - p
    shape = (x.shape[0],) + (1,) * (x.dim() - 1)
    mask = torch.empty(shape, dtype=x.dtype).bernoulli_(keep, generator=generator)
    return x * mask / keep


class DropPath(nn.Module):
    def __init__(self, p: float):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return drop_path(x, self.p, self.training)
