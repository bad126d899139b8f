"""Training pieces the lifelong engine uses (reference_spec.md §4.1, §5.1, §7.2).

* AdamW with the code's settings (lr 1e-4, betas (0.9, 0.999), weight decay 1e-4, eps 1e-8)
  over ``optimizer_parameters``: every parameter, except that with ``optimize_prompts = false``
  (official) the codebook is left out, as in the code where the optimizer is built before the
  prompts are re-created;
* one step: zero the optimizer's gradients, loss, backward, global-norm clipping at 100 over
  **all** parameters (official: the prompts' stale, never-zeroed gradients count too), step;
* exact freezing (paper): codebook rows of earlier tasks, and the other tasks' slices of the
  task-specific mode factors, are restored after the step, so neither their gradient (already
  zero) nor AdamW's decoupled weight decay moves them;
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


TASK_FACTORS = ("CP_lambda", ".CP_attention", ".mlp_CP")


def trainable_row_ranges(policy) -> list[tuple[torch.nn.Parameter, int, int]]:
    """(param, start, end): only rows [start, end) of the leading axis may change in a step.

    * paper codebook (``optimize_prompts``): rows of earlier tasks are frozen, [kM, pool) may move;
    * task-specific mode-approximation factors (Q^k, lambda^k with a task axis): only the active
      task's slice may move.
    Everything outside is restored after the step, so AdamW's decoupled weight decay, which
    scales whole tensors, cannot touch it either.
    """
    ranges = []
    if hasattr(policy, "prompt") and policy.cfg.switches.optimize_prompts:
        frozen, _ = policy.prompt.trainable_rows()
        if frozen:
            ranges += [(p, frozen, p.shape[0]) for p in policy.prompt.parameters()]
    ma = getattr(policy, "ma", None)
    if ma is not None and ma.task_slots > 1:
        k = ma.active_task
        ranges += [(p, k, k + 1) for n, p in policy.named_parameters()
                   if n == "CP_lambda" or n.endswith(TASK_FACTORS[1:])]
    return ranges


def train_step(policy, optimizer: torch.optim.Optimizer, batch: dict, penalty=None, edit=None) -> tuple[float, float]:
    """One step; returns (total loss, grad norm before clipping).

    The lifelong algorithms' hooks (speci_ref/lifelong.py): `penalty(policy)` is added to the loss
    before backward (EWC; the loss returned stays the policy's), `edit(policy)` changes the
    gradients after clipping (PackNet's masks).
    """
    optimizer.zero_grad(set_to_none=False)
    total, _, _ = policy.loss(batch, train=True)
    (total + penalty(policy) if penalty else total).backward()
    norm = torch.nn.utils.clip_grad_norm_([p for p in policy.parameters() if p.grad is not None], CLIP_NORM)
    if edit:
        edit(policy)
    keep = [(p, a, b, p.data.clone()) for p, a, b in trainable_row_ranges(policy)]
    optimizer.step()
    with torch.no_grad():
        for p, a, b, saved in keep:
            p.data[:a] = saved[:a]
            p.data[b:] = saved[b:]
    return total.item(), norm.item()
