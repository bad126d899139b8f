"""The expandable skill codebook: paper Eq. (4)-(6), reference_spec.md §2.8, §7.1-7.6.

Per skill layer l the codebook holds skill vectors P_l (pool x l_p x E), keys K_l (pool x E)
and attention vectors A_l (pool x E); each task adds M = ``skills_per_task`` slots. The
operations are plain functions so they can be tested (and mirrored in Rust) one by one:

* :func:`gram_schmidt` — rows [s, f) become orthonormal to every earlier row (classical
  Gram-Schmidt exactly as the authors' code computes it), rows >= f become zero;
* :func:`slot_window` — which slots a forward pass reads and which of them are frozen;
* :func:`select_top_c` — Eq. (5)-(6): cosine similarity of (x ⊙ A_k) with K_k, top-C, softmax;
* :func:`ortho_penalty` — the code's mean((X X^T - I)^2).

:class:`SkillCodebook` wires them up as the authors' ``CodaPrompt`` (same parameter names
``e_p_{l}``, ``e_k_{l}``, ``e_a_{l}``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from .config import ResolvedConfig

DEGENERATE = 1e-8  # the code's threshold on a squared norm before it redraws a vector


def gram_schmidt(rows: torch.Tensor, start: int, end: int,
                 draw: Callable[[int], torch.Tensor]) -> torch.Tensor:
    """Re-initialise rows [start, end) of a (n, d) matrix; keep [0, start); zero [end, n).

    Each new row is a fresh draw (``draw(d)``, standard normal in the model) minus its
    projections onto every earlier row of the output, then L2-normalised. As in the code,
    the projections are taken of the *original* draw (classical Gram-Schmidt) and earlier
    rows with squared norm < 1e-8 are skipped; a draw whose residual is degenerate is
    redrawn (restart) instead of being normalised into noise.
    """
    n, d = rows.shape
    if not 0 <= start <= end <= n:
        raise ValueError(f"gram_schmidt: slot range [{start}, {end}) outside 0..{n}")
    out = torch.zeros_like(rows)
    out[:start] = rows[:start]
    for k in range(start, end):
        earlier = int(((out[:k] * out[:k]).sum(dim=1) >= DEGENERATE).sum())
        if earlier >= d:
            # Past d independent rows every residual is degenerate: refuse instead of redrawing forever.
            raise ValueError(f"gram_schmidt: row {k} cannot be orthogonal to {earlier} earlier rows in {d} dimensions")
        while True:
            v = draw(d).to(rows.dtype)
            u = v.clone()
            for j in range(k):
                uj = out[j]
                denom = (uj * uj).sum()
                if denom < DEGENERATE:
                    continue
                u = u - (v * uj).sum() / denom * uj
            if (u * u).sum() >= DEGENERATE * (v * v).sum():
                break
        out[k] = u
    out[start:end] = out[start:end] / out[start:end].norm(dim=1, keepdim=True)
    return out


@dataclass(frozen=True)
class SlotWindow:
    """Slots [0, end) are read; [0, frozen) of them are detached (no gradient)."""
    end: int
    frozen: int


def slot_window(mode: str, task: int, per_task: int, train: bool) -> SlotWindow:
    """Which slots a forward pass reads (§7.1).

    ``actual`` (paper): at task k read [0, (k+1)M); in training [0, kM) are frozen.
    ``hardcoded`` (code): forward forces task_count = 1: read [0, 2M); in training [0, M) frozen.
    """
    if mode == "hardcoded":
        task = 1
    if task < 0:
        raise ValueError(f"slot_window: task {task} < 0")
    return SlotWindow(end=(task + 1) * per_task, frozen=task * per_task if train else 0)


def select_top_c(query: torch.Tensor, keys: torch.Tensor, attn: torch.Tensor, top_c: int) -> torch.Tensor:
    """Eq. (5)-(6): weights alpha (..., n_slots), at most C non-zero, summing to 1.

    gamma_k = cos(query ⊙ A_k, K_k) (normalisation with eps 1e-12 as F.normalize); the C
    largest go through a softmax, the rest are zero. Ties follow ``torch.topk``.
    """
    a_query = query[..., None, :] * attn                  # (..., n, E)
    q = F.normalize(a_query, dim=-1)
    k = F.normalize(keys, dim=-1)
    gamma = (q * k).sum(-1)                               # (..., n)
    c = min(top_c, gamma.shape[-1])
    values, index = torch.topk(gamma, c, dim=-1)
    return torch.zeros_like(gamma).scatter(-1, index, torch.softmax(values, dim=-1))


def ortho_penalty(t: torch.Tensor) -> torch.Tensor:
    """mean((T T^T - I)^2) over the n x n entries (runs on any device, unlike the code's .cuda())."""
    eye = torch.eye(t.shape[0], dtype=t.dtype, device=t.device)
    return ((t @ t.T - eye) ** 2).mean()


class SkillCodebook(nn.Module):
    """The authors' CodaPrompt with the paper's growth rule as an option (§2.8, §7.1-7.6)."""

    def __init__(self, cfg: ResolvedConfig, generator: torch.Generator | None = None):
        super().__init__()
        s, sw = cfg.size, cfg.switches
        self.per_task = s.skills_per_task
        self.pool = cfg.pool_size
        self.p_length = s.prompt_length
        self.top_c = s.top_c
        self.mode = sw.prompt_task_count
        self.pooled = sw.prefix == "pooled"
        self.ortho_mu = sw.ortho_mu
        self.layers = list(range(s.num_layers))
        self.task_count = 0
        self.multitask = False
        self.generator = generator
        E = s.embed_size
        for l in self.layers:
            # The code fills with U(0,1) and immediately replaces it by Gram-Schmidt at task 0.
            self.register_parameter(f"e_p_{l}", nn.Parameter(torch.zeros(self.pool, self.p_length, E)))
            self.register_parameter(f"e_k_{l}", nn.Parameter(torch.zeros(self.pool, E)))
            self.register_parameter(f"e_a_{l}", nn.Parameter(torch.zeros(self.pool, E)))
        self.expand(0)

    def _draw(self, d: int) -> torch.Tensor:
        return torch.randn(d, generator=self.generator)

    @torch.no_grad()
    def expand(self, task: int) -> None:
        """Task boundary: keep slots [0, kM), fresh orthonormal [kM, (k+1)M), zero the rest.

        In place, so an optimizer keeps tracking the same tensors; whether the prompts are
        in the optimizer at all is the trainer's business (switch ``optimize_prompts``).
        """
        if not 0 <= task < self.pool // self.per_task:
            raise ValueError(f"expand: task {task} outside 0..{self.pool // self.per_task - 1}")
        self.task_count = task
        self.multitask = False
        start, end = task * self.per_task, (task + 1) * self.per_task
        for l in self.layers:
            for name in ("e_k", "e_a", "e_p"):
                p = getattr(self, f"{name}_{l}")
                flat = p.data.reshape(self.pool, -1)
                p.data.copy_(gram_schmidt(flat, start, end, self._draw).reshape(p.shape))

    @torch.no_grad()
    def start_multitask(self) -> None:
        """Multitask training (all tasks at once, §4.6).

        ``actual`` (paper): the whole pool is orthonormalised and trained, and every forward reads
        it all. ``hardcoded`` (code, [verified]): ``process_task_count(-1)`` gives s = -M, f = 0,
        so Gram-Schmidt fills rows [pool - M, pool) with normalised draws and zeroes the rest,
        while forward still reads slots [0, 2M): under Multitask the code's prompts are all zero.
        """
        self.multitask = True
        for l in self.layers:
            for name in ("e_k", "e_a", "e_p"):
                p = getattr(self, f"{name}_{l}")
                flat = p.data.reshape(self.pool, -1)
                if self.mode == "actual":
                    new = gram_schmidt(flat, 0, self.pool, self._draw)
                else:
                    new = torch.zeros_like(flat)
                    for k in range(self.pool - self.per_task, self.pool):
                        v = self._draw(flat.shape[1])
                        new[k] = v / v.norm()
                p.data.copy_(new.reshape(p.shape))

    def _window(self, train: bool) -> SlotWindow:
        if self.multitask and self.mode == "actual":
            return SlotWindow(end=self.pool, frozen=0)
        return slot_window(self.mode, self.task_count, self.per_task, train)

    def trainable_rows(self) -> tuple[int, int]:
        """Rows the optimizer may move at the current task (all other rows stay bit-identical)."""
        w = self._window(train=True)
        return w.frozen, w.end

    def window(self, l: int, train: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        w = self._window(train)
        out = []
        for name in ("e_k", "e_a", "e_p"):
            p = getattr(self, f"{name}_{l}")
            out.append(torch.cat((p[:w.frozen].detach(), p[w.frozen:w.end])) if w.frozen else p[:w.end])
        return out[0], out[1], out[2]

    def forward(self, query: torch.Tensor, l: int, train: bool):
        """Prefix (Ek, Ev) for skill layer l and the layer's ortho loss; also returns alpha.

        query (B, N, E) -> alpha (B, N, n) -> P~ = sum alpha_k P_k (B, N, l_p, E), split in
        halves. With ``prefix = pooled`` the token mean selects one prefix per sample.
        """
        K, A, P = self.window(l, train)
        if self.pooled:
            query = query.mean(dim=1, keepdim=True)
        alpha = select_top_c(query, K, A, self.top_c)
        prefix = torch.einsum("bnk,kle->bnle", alpha, P)
        half = self.p_length // 2
        ek, ev = prefix[:, :, :half], prefix[:, :, half:]
        loss = query.new_zeros(())
        if train and self.ortho_mu > 0:
            loss = self.ortho_mu * (ortho_penalty(K) + ortho_penalty(A) + ortho_penalty(P.reshape(P.shape[0], -1)))
        return (ek, ev), loss, alpha
