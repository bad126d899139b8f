"""The two temporal decoders (paper Sec. III-C/D; reference_spec.md §2.7, §2.9, §3.1).

* :class:`SkillDecoder` — high-level skill inference. Layer l: the codebook turns the layer's
  query into prefixes (Eq. 4-6), then x += MSA(LN1 x), x += MCA(LN1 x; [prefix | tokens])
  (Eq. 7; the same LN1 module for both), x += DropPath(FF(LN2 x)).
* :class:`ActionDecoder` — low-level action execution: x += MSA(LN1 x), x += DropPath(FF(LN2 x)).
  Without mode approximation it is exactly the code's plain ``TransformerDecoder`` (ResNet-T).
Pre-norm, no final LayerNorm; stochastic depth only on the FF branch (the code's attention
residuals call ``drop_path`` with p = 0).
"""
from __future__ import annotations

import torch
from torch import nn

from .attention import FeedForward, ModeApproxFeedForward, PromptAttention, SelfAttention
from .codebook import SkillCodebook
from .config import ResolvedConfig
from .mode_approx import ModeApprox
from .temporal import DropPath, block_causal_mask, prompt_mask


class Norm(nn.Module):
    """LayerNorm wrapper; the code's state dict reads ``...0.norm.weight``."""

    def __init__(self, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x)


def _feed_forward(cfg: ResolvedConfig, dim: int, hidden: int, ma: ModeApprox | None) -> nn.Module:
    if ma is not None and cfg.switches.ma_on_mlp:
        return ModeApproxFeedForward(dim, hidden, cfg.size.dropout, cfg.switches.cp_mlp_dropout, ma)
    return FeedForward(dim, hidden, cfg.size.dropout)


def _mlp_ma(cfg: ResolvedConfig, ma: ModeApprox | None) -> ModeApprox | None:
    return ma if cfg.switches.ma_on_mlp else None


class SkillDecoder(nn.Module):
    def __init__(self, cfg: ResolvedConfig, ma: ModeApprox | None, with_prompts: bool):
        super().__init__()
        s = cfg.size
        E, H, D, p = s.embed_size, s.num_heads, s.head_output_size, s.dropout
        self.cfg = cfg
        self.with_prompts = with_prompts
        self.layers = nn.ModuleList(
            nn.ModuleList([Norm(E), SelfAttention(E, H, D, p, ma), PromptAttention(E, H, D, p, ma), Norm(E),
                           _feed_forward(cfg, E, s.mlp_hidden_size, ma)])
            for _ in range(s.num_layers))
        self.drop_path = DropPath(p)

    def forward(self, x: torch.Tensor, tokens_per_step: int, ma: ModeApprox | None,
                codebook: SkillCodebook | None, train: bool):
        """x (B, N, E) -> (x, prompt loss, [alpha per layer])."""
        B, N, _ = x.shape
        T = N // tokens_per_step
        mask = block_causal_mask(T, tokens_per_step)
        sw = self.cfg.switches
        n_prefix = 1 if sw.prefix == "pooled" else N
        pmask = prompt_mask(T, tokens_per_step, n_prefix, sw.prompt_mask) if self.with_prompts else mask
        state = x
        loss = x.new_zeros(())
        alphas = []
        for l, (ln1, msa, mca, ln2, ff) in enumerate(self.layers):
            prefix = None
            if self.with_prompts:
                query = state if sw.prompt_query == "state_embedding" else x
                prefix, layer_loss, alpha = codebook(query, l, train)
                loss = loss + layer_loss
                alphas.append(alpha)
            x = x + msa(ln1(x), mask, ma)
            x = x + mca(ln1(x), pmask, ma, prefix)
            x = x + self.drop_path(ff(ln2(x), _mlp_ma(self.cfg, ma)))
        return x, loss, alphas


class ActionDecoder(nn.Module):
    def __init__(self, cfg: ResolvedConfig, ma: ModeApprox | None, num_layers: int | None = None,
                 dim: int | None = None, heads: int | None = None, head_size: int | None = None,
                 mlp_hidden: int | None = None):
        super().__init__()
        s = cfg.size
        E = dim or s.embed_size
        H, D = heads or s.num_heads, head_size or s.head_output_size
        self.cfg = cfg
        self.layers = nn.ModuleList(
            nn.ModuleList([Norm(E), SelfAttention(E, H, D, s.dropout, ma), Norm(E),
                           _feed_forward(cfg, E, mlp_hidden or s.mlp_hidden_size, ma)])
            for _ in range(num_layers or s.num_layers))
        self.drop_path = DropPath(s.dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None, ma: ModeApprox | None) -> torch.Tensor:
        for ln1, msa, ln2, ff in self.layers:
            x = x + msa(ln1(x), mask, ma)
            x = x + self.drop_path(ff(ln2(x), _mlp_ma(self.cfg, ma)))
        return x
