"""The lifelong algorithms as hooks over a compact loop on in-memory batches (reference_spec.md §4),
for the differential check of the Rust engine (src/lifelong/algorithms/, src/verify/parity/lifelong.rs).

Written from the spec, not from the Rust code, so that the two can disagree:

* Sequential (§4.1): plain steps (``train.py``'s AdamW, clipping at 100, the paper's exact freezing
  of earlier codebook rows and other tasks' mode factors);
* ER (§4.2): every step of task k > 0 concatenates the current batch and one replay batch of an
  earlier task along the batch axis, one mean loss;
* PackNet (§4.3): a uint8 owner mask on the weight of every ``nn.Conv2d`` and ``nn.Linear``
  module; at ``start_task(k)`` free entries go to k + 1; each step runs BatchNorm in eval mode and,
  after clipping, zeroes the gradient of weights task k does not own, of every masked layer's bias
  and of every BatchNorm / LayerNorm parameter; ``prune(k)`` keeps the largest 25 % of task k's
  weights per layer (kthvalue cut-off at round(0.75 n), ``|w| <= cut`` freed and zeroed); the
  evaluation view of task j zeroes the weights with mask 0 or > j + 1;
* TSP (§4.4): PackNet whose masks skip modules named with ``CP`` (the CP re-initialisation is a
  random draw and is left to the Rust tests; with the paper variant's task-specific factors there
  is none);
* EWC (§4.5, a working one): after a task, F_new = the mean over its batches of the squared
  gradients of the training loss (BatchNorm in eval mode, so the pass moves no statistics),
  F <- gamma F + F_new, anchor = the task's final weights; later steps add
  lambda * sum F (theta - theta*)^2 to the loss.

:func:`lifelong_case` runs two tasks and stores what the Rust side replays segment by segment,
each segment starting from this side's state so that exact rules (masks, views) are compared
exactly and arithmetic (losses, gradients, Fisher) within the training tolerances.
"""
from __future__ import annotations

import copy

import torch
from torch import nn

from .config import ResolvedConfig
from .golden import Case, make_batch
from .train import make_optimizer, train_step

ALGOS = ("sequential", "er", "packnet", "tsp", "ewc")
PRUNE_FRACTION, EWC_LAMBDA, EWC_GAMMA = 0.75, 5e4, 0.9
NORMS = (nn.BatchNorm1d, nn.BatchNorm2d, nn.LayerNorm)


def as_policy_batch(raw: dict) -> dict:
    """A stored batch as the policy reads it, in torch's default dtype (f32, or f64 for the exact run)."""
    dtype = torch.get_default_dtype()
    obs = {cam: u8.to(dtype) / 255.0 for cam, u8 in raw["obs_u8"].items()}
    obs.update(joint_states=raw["joint_states"].to(dtype), gripper_states=raw["gripper_states"].to(dtype))
    return {"obs": obs, "task_emb": raw["task_emb"].to(dtype), "actions": raw["actions"].to(dtype)}


def concat(a: dict, b: dict) -> dict:
    """ER's batch: the current samples, then the replayed ones, along the batch axis."""
    return {"obs_u8": {c: torch.cat([a["obs_u8"][c], b["obs_u8"][c]]) for c in a["obs_u8"]},
            **{k: torch.cat([a[k], b[k]]) for k in ("joint_states", "gripper_states", "task_emb", "actions")}}


class Sequential:
    def start_task(self, policy, k: int) -> None:
        pass

    def batch(self, current: dict, step: int) -> dict:
        return current

    def prepare(self, policy) -> None:
        pass

    def penalty(self, policy) -> torch.Tensor | float:
        return 0.0

    def edit_grads(self, policy) -> None:
        pass

    def end_task(self, policy, k: int, batches: list[dict]) -> None:
        pass


class ER(Sequential):
    def __init__(self) -> None:
        self.buffer: list[dict] = []
        self.task = 0

    def start_task(self, policy, k: int) -> None:
        self.task = k

    def batch(self, current: dict, step: int) -> dict:
        if self.task == 0 or not self.buffer:
            return current
        return concat(current, self.buffer[step % len(self.buffer)])

    def end_task(self, policy, k: int, batches: list[dict]) -> None:
        self.buffer += batches


class PackNet(Sequential):
    def __init__(self, policy, tsp: bool) -> None:
        self.masked = {f"{n}.weight": m for n, m in policy.named_modules()
                       if isinstance(m, (nn.Conv2d, nn.Linear)) and not (tsp and "CP" in n)}
        self.masks = {n: torch.zeros_like(m.weight, dtype=torch.uint8) for n, m in self.masked.items()}
        self.task = 0

    def start_task(self, policy, k: int) -> None:
        self.task = k
        for m in self.masks.values():
            m[m == 0] = k + 1

    def prepare(self, policy) -> None:
        for m in policy.modules():
            if isinstance(m, NORMS):
                m.eval()

    def edit_grads(self, policy) -> None:
        for name, module in self.masked.items():
            if module.weight.grad is not None:
                module.weight.grad[self.masks[name] != self.task + 1] = 0
            if module.bias is not None and module.bias.grad is not None:
                module.bias.grad.zero_()
        for m in policy.modules():
            if isinstance(m, NORMS):
                for p in (m.weight, m.bias):
                    if p is not None and p.grad is not None:
                        p.grad.zero_()

    @torch.no_grad()
    def prune(self, k: int) -> None:
        for name, module in self.masked.items():
            mask, w = self.masks[name], module.weight
            owned = w[mask == k + 1].abs()
            rank = round(PRUNE_FRACTION * owned.numel())
            if rank > 0:
                cut = owned.kthvalue(rank).values
                mask[(mask == k + 1) & (w.abs() <= cut)] = 0
            w[mask == 0] = 0

    def view(self, state: dict, j: int) -> dict:
        out = dict(state)
        for name, mask in self.masks.items():
            out[name] = torch.where((mask == 0) | (mask > j + 1), torch.zeros_like(state[name]), state[name])
        return out


class EWC(Sequential):
    def __init__(self) -> None:
        self.fisher: dict[str, torch.Tensor] = {}
        self.anchor: dict[str, torch.Tensor] = {}

    def penalty(self, policy):
        terms = [(self.fisher[n] * (p - self.anchor[n]) ** 2).sum()
                 for n, p in policy.named_parameters() if n in self.fisher]
        return EWC_LAMBDA * torch.stack(terms).sum() if terms else 0.0

    def end_task(self, policy, k: int, batches: list[dict]) -> None:
        fresh = task_fisher(policy, batches)
        for n, f in fresh.items():
            self.fisher[n] = EWC_GAMMA * self.fisher[n] + f if n in self.fisher else f
        self.anchor = {n: p.detach().clone() for n, p in policy.named_parameters()}


def task_fisher(policy, batches: list[dict]) -> dict[str, torch.Tensor]:
    """The mean over `batches` of the squared gradients of the training loss, BatchNorm in eval mode."""
    modes = {m: m.training for m in policy.modules()}
    for m in policy.modules():
        if isinstance(m, NORMS):
            m.eval()
    sums: dict[str, torch.Tensor] = {}
    for raw in batches:
        policy.zero_grad(set_to_none=True)
        total, _, _ = policy.loss(as_policy_batch(raw), train=True)
        total.backward()
        for n, p in policy.named_parameters():
            if p.grad is not None:
                sums[n] = sums.get(n, 0) + p.grad.detach() ** 2
    policy.zero_grad(set_to_none=True)
    for m, was in modes.items():
        m.train(was)
    return {n: s / len(batches) for n, s in sums.items()}


def new_algo(algo: str, policy):
    if algo in ("packnet", "tsp"):
        return PackNet(policy, tsp=algo == "tsp")
    return {"sequential": Sequential, "er": ER, "ewc": EWC}[algo]()


def run_steps(policy, algo, batches: list[dict], steps: int, lr: float) -> tuple[list[float], list[float]]:
    """`steps` steps on `batches` in turn through `algo`'s hooks, a fresh AdamW: (losses, grad norms)."""
    opt = make_optimizer(policy, lr=lr)
    losses, norms = [], []
    for step in range(steps):
        policy.train()
        algo.prepare(policy)
        raw = algo.batch(batches[step % len(batches)], step)
        loss, norm = train_step(policy, opt, as_policy_batch(raw), penalty=algo.penalty, edit=algo.edit_grads)
        losses.append(loss)
        norms.append(norm)
    return losses, norms


def _series(losses: list[float], norms: list[float]) -> dict[str, torch.Tensor]:
    return {"losses": torch.tensor(losses, dtype=torch.float32), "grad_norms": torch.tensor(norms, dtype=torch.float32)}


def _segment(policy, hooks, batches: list[dict], steps: int, lr: float) -> tuple[dict, dict]:
    """One task's steps in f32 (``policy`` and ``hooks`` move on), and the same steps from the same
    start in float64 on copies: the exact trajectory that arbitrates the comparison, as in the
    training cases (golden.py, `_exact_run`: Adam divides by sqrt(v), so a conv weight whose batch
    gradient is mostly cancellation can move by ~lr on one side and not the other)."""
    _detach_caches(policy)
    policy64, hooks64 = copy.deepcopy((policy, hooks))
    out = {**_series(*run_steps(policy, hooks, batches, steps, lr)), **_prefixed("end.", policy.state_dict())}
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        policy64.double()
        for store in (getattr(hooks64, "fisher", {}), getattr(hooks64, "anchor", {})):
            for n in store:
                store[n] = store[n].double()
        exact = {**_series(*run_steps(policy64, hooks64, batches, steps, lr)), **_prefixed("end.", policy64.state_dict())}
    finally:
        torch.set_default_dtype(previous)
    return out, {k: v.float() if v.is_floating_point() else v for k, v in exact.items()}


def _detach_caches(policy) -> None:
    """Detach what the last forward left on the modules for inspection (attention maps, the
    prompt weights alpha): graph tensors cannot be deep-copied."""
    for m in policy.modules():
        for k, v in list(vars(m).items()):
            if isinstance(v, torch.Tensor) and not v.is_leaf:
                setattr(m, k, v.detach())
            elif isinstance(v, list) and any(isinstance(x, torch.Tensor) and not x.is_leaf for x in v):
                setattr(m, k, [x.detach() if isinstance(x, torch.Tensor) else x for x in v])


def _prefixed(prefix: str, items: dict) -> dict:
    return {f"{prefix}{k}": v for k, v in items.items()}


def lifelong_case(name: str, cfg: ResolvedConfig, algo: str, seed: int, steps: int = 3, lr: float = 1e-3,
                  batch_size: int = 2, init_case: str | None = None) -> Case:
    """Two tasks of `algo` on the tiny policy of `cfg`, two batches per task, `steps` steps each.

    Each segment's f32 outputs have their float64 counterpart ``exact.*`` (see `_segment`).
    Stored: ``param.*`` (the start; with `init_case`, the golden model case of the same config and
    seed holds it instead), ``input.task{k}.batch{i}.*``; ``output.task0.*`` (losses, grad
    norms, ``end.*`` the whole state after task 0's steps); PackNet / TSP: ``output.prune.mask.*``
    and ``output.pruned.*`` (the masked weights after task 0's pruning of that state); EWC: ``output.fisher.*`` (task 0's
    Fisher at that state); ``input.draws`` and ``output.expanded.*`` (task 1's codebook expansion
    of the state task 1 starts from: ``pruned`` or ``end``); ``output.task1.*`` (task 1's steps from
    there, the algorithm's state restored from this side: masks, Fisher and anchor, the replay
    batches = task 0's); PackNet / TSP: ``output.view0.*``, task 0's evaluation view of the final state.
    """
    from .policies import build_policy
    if algo not in ALGOS:
        raise ValueError(f"lifelong case: algo `{algo}` unknown; expected one of {', '.join(ALGOS)}")
    policy = build_policy(cfg, seed).train()
    g = torch.Generator().manual_seed(seed + 29)
    batches = [[make_batch(cfg, batch_size, g) for _ in range(2)] for _ in range(2)]
    case = Case(name, f"{algo} over 2 tasks x {steps} steps of the tiny {cfg.policy} ({cfg.variant}): losses, "
                "grad norms and states per task; masks, views, Fisher and codebook expansion at the boundary", cfg, seed)
    case.extra = {"kind": "lifelong", "algo": algo, "steps": steps, "lr": lr, "prune_fraction": PRUNE_FRACTION,
                  "ewc_lambda": EWC_LAMBDA, "ewc_gamma": EWC_GAMMA}
    if init_case:
        case.extra["init_case"] = init_case
    else:
        case.put("param.", policy.state_dict())
    for k, task in enumerate(batches):
        for i, raw in enumerate(task):
            case.put(f"input.task{k}.batch{i}.", {**{f"{c}_u8": u for c, u in raw["obs_u8"].items()},
                                                   **{f: raw[f] for f in ("joint_states", "gripper_states", "task_emb", "actions")}})
    hooks = new_algo(algo, policy)
    hooks.start_task(policy, 0)
    out, exact = _segment(policy, hooks, batches[0], steps, lr)
    case.put("output.task0.", out)
    case.put("exact.task0.", exact)
    if isinstance(hooks, PackNet):
        hooks.prune(0)
        case.put("output.prune.mask.", hooks.masks)
        case.put("output.pruned.", {n: t for n, t in policy.state_dict().items() if n in hooks.masks})
    hooks.end_task(policy, 0, batches[0])
    if isinstance(hooks, EWC):
        case.put("output.fisher.", hooks.fisher)
    drawn: list[torch.Tensor] = []
    if hasattr(policy, "prompt") and policy.cfg.ablation.codebook:
        base = policy.prompt._draw
        policy.prompt._draw = lambda d: drawn.append(base(d)) or drawn[-1]
    policy.start_task(1)
    if hasattr(policy, "prompt"):
        del policy.prompt._draw
        if not cfg.switches.optimize_prompts:
            # The code's process_task_count replaces the K, A, P Parameters (reference_spec.md §7.2):
            # their stale gradients, which count in the clip norm, start again from none each task.
            for p in policy.prompt.parameters():
                p.grad = None
    case.put("input.", {"draws": torch.cat(drawn) if drawn else torch.zeros(0)})
    case.put("output.expanded.", {n: t for n, t in policy.state_dict().items() if n.startswith("prompt.")})
    hooks.start_task(policy, 1)
    out, exact = _segment(policy, hooks, batches[1], steps, lr)
    case.put("output.task1.", out)
    case.put("exact.task1.", exact)
    if isinstance(hooks, PackNet):
        case.put("output.view0.", {n: t for n, t in hooks.view(policy.state_dict(), 0).items() if n in hooks.masks})
    return case


def lifelong_cases(cfg: ResolvedConfig, seed: int) -> list[Case]:
    """The golden set, from the start of the model case `speci_<variant>_task0`: PackNet, whose
    masks, pruning and views are exact rules worth a check without torch. The other algorithms
    (and the official variant) are live cases (tests/parity_live.rs): each adds 1.4-2 MB, and
    golden/ stays under its 10 MB budget (tests/test_text_golden.py)."""
    return [lifelong_case(f"lifelong_packnet_{cfg.variant}", copy.deepcopy(cfg), "packnet", seed,
                          init_case=f"speci_{cfg.variant}_task0")]
