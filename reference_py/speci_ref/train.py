"""Training pieces the lifelong engine uses (reference_spec.md §4.1, §5.1, §7.2).

* AdamW with the code's settings (lr 1e-4, betas (0.9, 0.999), weight decay 1e-4, eps 1e-8)
  over ``optimizer_parameters``: every parameter, except that with ``optimize_prompts = false``
  (official) the codebook is left out, as in the code where the optimizer is built before the
  prompts are re-created;
* one step: zero the optimizer's gradients, loss, backward, global-norm clipping at 100 over
  **all** parameters (official: the prompts' stale, never-zeroed gradients count too), step;
* exact freezing (paper): codebook rows of earlier tasks are restored after the step, so
  neither their gradient (already zero) nor AdamW's decoupled weight decay moves them;
* the cosine learning-rate schedule, stepped once per epoch.
"""
from __future__ import annotations

import math

import torch

LR, BETAS, WEIGHT_DECAY, EPS, CLIP_NORM = 1e-4, (0.9, 0.999), 1e-4, 1e-8, 100.0
T_MAX, ETA_MIN = 50, 1e-5


def optimizer_parameters(policy) -> list[torch.nn.Parameter]:
    params = [p for n, p in policy.named_parameters()]
    if not policy.cfg.switches.optimize_prompts and hasattr(policy, "prompt"):
        prompt = {id(p) for p in policy.prompt.parameters()}
        params = [p for p in params if id(p) not in prompt]
    return params


def make_optimizer(policy, lr: float = LR) -> torch.optim.AdamW:
    return torch.optim.AdamW(optimizer_parameters(policy), lr=lr, betas=BETAS, eps=EPS, weight_decay=WEIGHT_DECAY)


def cosine_lr(epoch: int, base: float = LR, t_max: int = T_MAX, eta_min: float = ETA_MIN) -> float:
    """CosineAnnealingLR's closed form after `epoch` scheduler steps."""
    return eta_min + (base - eta_min) * (1 + math.cos(math.pi * epoch / t_max)) / 2


def _frozen_rows(policy) -> list[tuple[torch.nn.Parameter, int]]:
    if not hasattr(policy, "prompt") or not policy.cfg.switches.optimize_prompts:
        return []
    frozen, _ = policy.prompt.trainable_rows()
    return [(p, frozen) for p in policy.prompt.parameters()] if frozen else []


def train_step(policy, optimizer: torch.optim.Optimizer, batch: dict) -> tuple[float, float]:
    """One step; returns (total loss, grad norm before clipping)."""
    optimizer.zero_grad(set_to_none=False)
    total, _, _ = policy.loss(batch, train=True)
    total.backward()
    norm = torch.nn.utils.clip_grad_norm_([p for p in policy.parameters() if p.grad is not None], CLIP_NORM)
    keep = [(p, rows, p.data[:rows].clone()) for p, rows in _frozen_rows(policy)]
    optimizer.step()
    with torch.no_grad():
        for p, rows, saved in keep:
            p.data[:rows] = saved
    return total.item(), norm.item()
