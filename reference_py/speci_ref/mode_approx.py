"""Mode approximation of the decoder weights: paper Eq. (10)-(11), reference_spec.md §2.10, §7.7-7.12.

For a module with ``n_w`` weight matrices (4 for an attention: q, k, v, o; 8 for an MLP: 4+4
chunks of fc1 and fc2) the update of weight w, in the ``y = x W^T`` convention, is

    dW_w^T = U^T · S_w · V^T,   U = CP_U.weight (R x E), V = CP_V.weight (E x R),

where the core slice S_w (R x R) is

* ``tucker`` (authors' code): S_w = (C x_3 P)[:, :, w] = sum_r C[:, :, r] P[r, w], with the
  shared R x R x R core C (``CP_C``) and the module's factor P (R x n_w);
* ``cp`` (paper Eq. 10): S_w = diag(lambda ⊙ P[:, w]): a diagonal core, so
  dW_w^T = sum_r lambda_r q_{r,w} u_r v_r^T, the CP form sum_r lambda_r u_r o v_r o q_r.

U and V are shared by every module of both decoders. With ``ma_task_specific`` the factors
P (= Q^k) and lambda^k carry a leading task axis and the active task picks the slice, so a
task's forward never touches another task's factors. V starts at zero, so the model starts
exactly at its base weights.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .config import ResolvedConfig


class ModeApprox(nn.Module):
    """The policy-level shared factors U, V (and core C or lambda). Modules call :meth:`slices`."""

    def __init__(self, cfg: ResolvedConfig):
        super().__init__()
        sw = cfg.switches
        self.form = sw.ma_form
        self.rank = sw.ma_rank
        self.init_style = sw.ma_init
        self.task_slots = cfg.size.n_tasks if sw.ma_task_specific else 1
        self.active_task = 0
        E, R = cfg.size.embed_size, sw.ma_rank
        # Parameter names follow the authors' state dict (CP_U.weight, CP_V.weight, CP_C).
        self.CP_U = nn.Linear(E, R, bias=False)
        self.CP_V = nn.Linear(R, E, bias=False)
        if self.form == "tucker":
            self.CP_C = nn.Parameter(torch.zeros(R, R, R))
        else:
            self.CP_lambda = nn.Parameter(torch.zeros(self._task_shape(R)))
        self.reset_shared()

    def _task_shape(self, *shape: int) -> tuple[int, ...]:
        return shape if self.task_slots == 1 else (self.task_slots, *shape)

    def new_factor(self, n_w: int) -> nn.Parameter:
        """A module's mode factor P (R x n_w), with a task axis when task-specific."""
        p = nn.Parameter(torch.zeros(self._task_shape(self.rank, n_w)))
        self.init_factor(p.data)
        return p

    def init_factor(self, p: torch.Tensor) -> None:
        """Code: xavier-uniform over (R, n_w); paper: Gaussian (std 1/sqrt(R), our choice: the paper gives none)."""
        slices = [p] if p.dim() == 2 else list(p)
        for s in slices:
            if self.init_style == "code":
                nn.init.xavier_uniform_(s)
            else:
                nn.init.normal_(s, std=1.0 / math.sqrt(self.rank))

    @torch.no_grad()
    def reset_shared(self) -> None:
        nn.init.zeros_(self.CP_V.weight)
        if self.init_style == "paper":
            nn.init.normal_(self.CP_U.weight, std=1.0 / math.sqrt(self.CP_U.in_features))
        if self.form == "tucker":
            nn.init.xavier_uniform_(self.CP_C)
        else:
            # "lambda^k (randomly initialized)": U(0, 1), our choice of distribution.
            nn.init.uniform_(self.CP_lambda, 0.0, 1.0)

    def set_task(self, task: int) -> None:
        """Select Q^k, lambda^k (task-specific form); a no-op index 0 otherwise."""
        if self.task_slots > 1:
            if not 0 <= task < self.task_slots:
                raise ValueError(f"task {task} outside the {self.task_slots} task-specific factor slots")
            self.active_task = task

    def _pick(self, t: torch.Tensor, task_axis_rank: int) -> torch.Tensor:
        return t[self.active_task] if t.dim() == task_axis_rank else t

    def slices(self, factor: torch.Tensor) -> torch.Tensor:
        """Core slices S (R x R x n_w) for one module's factor."""
        p = self._pick(factor, 3)
        if self.form == "tucker":
            return self.CP_C @ p
        lam = self._pick(self.CP_lambda, 2)
        weights = lam[:, None] * p                       # (R, n_w)
        eye = torch.eye(self.rank, dtype=p.dtype, device=p.device)
        return eye[:, :, None] * weights[None, :, :]     # diag per slice, laid out (R, R, n_w)

    def branch(self, x: torch.Tensor, slice_w: torch.Tensor, dropout: nn.Module) -> torch.Tensor:
        """V(drop(U(x) · S_w)): the update's contribution x · dW_w^T for an E-wide input."""
        return self.CP_V(dropout(self.CP_U(x) @ slice_w))


def reconstruct_delta(ma: ModeApprox, factor: torch.Tensor) -> torch.Tensor:
    """dW_w^T = U^T S_w V^T for every w: shape (n_w, E, E). Used by tests and the Rust parity check."""
    s = ma.slices(factor)
    u, v = ma.CP_U.weight, ma.CP_V.weight                # (R, E), (E, R)
    return torch.einsum("ri,rsw,js->wij", u, s, v)
