"""Attention and feed-forward blocks of the two decoders, with optional mode approximation.

Paper Eq. (7) (prefix-tuning into the MCA) and Eq. (11) (H = W X + (sum_r ...) X); shapes and
quirks in reference_spec.md §2.7 and §2.9. Every block takes ``ma`` (the policy's
:class:`~speci_ref.mode_approx.ModeApprox`) or ``None``:

* with mode approximation the output projection is ``proj`` (and the code's never-used
  ``output_layer`` is kept, dead, so state dicts match); each of q, k, v, o gets
  V(drop(U(x) S_w)) added; the module's factor is ``CP_attention`` (R x 4);
* without it, ``output_layer`` (Linear + Dropout) is the projection, as in the code's plain
  ``Attention``.
There is no dropout on attention probabilities; masked logits are -inf.
"""
from __future__ import annotations

import torch
from torch import nn

from .mode_approx import ModeApprox


def _heads(x: torch.Tensor, h: int) -> torch.Tensor:
    B, N, _ = x.shape
    return x.reshape(B, N, h, -1).transpose(1, 2)


def _attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, scale: float, mask: torch.Tensor | None):
    logits = (q @ k.transpose(-2, -1)) * scale
    if mask is not None:
        logits = logits.masked_fill(~mask, float("-inf"))
    attn = logits.softmax(dim=-1)
    B, H, N, D = q.shape
    return (attn @ v).transpose(1, 2).reshape(B, N, H * D), attn


class _Projection(nn.Module):
    """Output projection shared by both attentions: `proj` + CP delta, or `output_layer`."""

    def _build_projection(self, dim: int, inner: int, dropout: float, with_ma: bool) -> None:
        self.output_layer = nn.Sequential(nn.Linear(inner, dim), nn.Dropout(dropout))
        self.dp = nn.Dropout(dropout)
        if with_ma:
            self.proj = nn.Linear(dim, dim)

    def _project(self, x: torch.Tensor, slices: torch.Tensor | None, ma: ModeApprox | None) -> torch.Tensor:
        if ma is None:
            return self.output_layer(x)
        out = self.proj(x) + ma.branch(x, slices[:, :, 3], self.dp)
        return self.dp(out)


class SelfAttention(_Projection):
    """MSA with fused qkv (no bias): the code's Hier_CP_Attention / CP_Attention_Action / Attention."""

    def __init__(self, dim: int, heads: int, head_size: int, dropout: float, ma: ModeApprox | None):
        super().__init__()
        self.heads, self.scale = heads, head_size ** -0.5
        self.qkv = nn.Linear(dim, 3 * heads * head_size, bias=False)
        self._build_projection(dim, heads * head_size, dropout, ma is not None)
        if ma is not None:
            self.CP_attention = ma.new_factor(4)
        self.last_attention = None

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None, ma: ModeApprox | None) -> torch.Tensor:
        B, N, _ = x.shape
        qkv = self.qkv(x)
        slices = None
        if ma is not None:
            slices = ma.slices(self.CP_attention)
            qkv = qkv + torch.cat([ma.branch(x, slices[:, :, w], self.dp) for w in range(3)], dim=-1)
        q, k, v = qkv.reshape(B, N, 3, self.heads, -1).permute(2, 0, 3, 1, 4)
        out, self.last_attention = _attend(q, k, v, self.scale, mask)
        return self._project(out, slices, ma)


class PromptAttention(_Projection):
    """MCA with separate q, k, v (no bias) and optional prefix keys/values (Eq. 7).

    The code's CP_Attention_Skill_Prompt: prefix (B, P, 1, E) is split into heads and put in
    front of the keys and values, so keys are [prefix | tokens].
    """

    def __init__(self, dim: int, heads: int, head_size: int, dropout: float, ma: ModeApprox | None):
        super().__init__()
        self.heads, self.scale = heads, head_size ** -0.5
        inner = heads * head_size
        self.q = nn.Linear(dim, inner, bias=False)
        self.k = nn.Linear(dim, inner, bias=False)
        self.v = nn.Linear(dim, inner, bias=False)
        self._build_projection(dim, inner, dropout, ma is not None)
        if ma is not None:
            self.CP_attention = ma.new_factor(4)
        self.last_attention = None

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None, ma: ModeApprox | None,
                prefix: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        q, k, v = self.q(x), self.k(x), self.v(x)
        slices = None
        if ma is not None:
            slices = ma.slices(self.CP_attention)
            q = q + ma.branch(x, slices[:, :, 0], self.dp)
            k = k + ma.branch(x, slices[:, :, 1], self.dp)
            v = v + ma.branch(x, slices[:, :, 2], self.dp)
        q, k, v = (_heads(t, self.heads) for t in (q, k, v))
        if prefix is not None:
            pk, pv = (_heads(p.reshape(p.shape[0], -1, p.shape[-1]), self.heads) for p in prefix)
            k, v = torch.cat([pk, k], dim=2), torch.cat([pv, v], dim=2)
        out, self.last_attention = _attend(q, k, v, self.scale, mask)
        return self._project(out, slices, ma)


class FeedForward(nn.Module):
    """Plain MLP (the code's TransformerFeedForwardNN, keys `net.0`, `net.3`)."""

    def __init__(self, dim: int, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(hidden, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, ma: ModeApprox | None = None) -> torch.Tensor:
        return self.net(x)


class ModeApproxFeedForward(nn.Module):
    """The code's CPTransformerFeedForwardNN: fc1/fc2 with a CP branch through 8 mode slices.

    F1 = reshape(S[:, :, 0:4], (R, 4R)), F2 = reshape(S[:, :, 4:8], (R, 4R)) row-major, so
    F[i, 4j + c] = S[i, j, c]; the branch output is then read back as 4 chunks of R
    (index c'R + r'), the code's "index scramble", reproduced exactly. Hidden = 4E.
    """

    def __init__(self, dim: int, hidden: int, dropout: float, cp_dropout: float, ma: ModeApprox):
        super().__init__()
        if hidden != 4 * dim:
            raise ValueError(f"mode approximation on the MLP needs hidden = 4 x dim, got {hidden} vs {dim}")
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)
        self.dp = nn.Dropout(cp_dropout)
        self.drop = nn.Dropout(dropout)
        self.mlp_CP = ma.new_factor(8)

    def forward(self, x: torch.Tensor, ma: ModeApprox) -> torch.Tensor:
        B, N, E = x.shape
        R = ma.rank
        s = ma.slices(self.mlp_CP)
        f1 = s[:, :, :4].reshape(R, 4 * R)
        f2 = s[:, :, 4:].reshape(R, 4 * R)
        h = self.fc1(x) + ma.CP_V(self.dp(ma.CP_U(x) @ f1).reshape(B, N, 4, R)).reshape(B, N, 4 * E)
        a = self.drop(self.act(h))
        y = self.fc2(a) + ma.CP_V(self.dp(ma.CP_U(a.reshape(B, N, 4, E)).reshape(B, N, 4 * R) @ f2.t()))
        return self.drop(y)
