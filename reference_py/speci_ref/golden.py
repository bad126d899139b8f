"""Golden tensors: ``python -m speci_ref.golden --out ../golden [--check ../golden]``.

For every module and for the whole tiny model (both variants; SPECI also after one and two
codebook expansions; the three baselines) this writes the inputs, the parameters and buffers
(the state dict), the outputs, and the gradients of a fixed scalar loss with respect to every
parameter and input, one safetensors file per case, plus ``manifest.json`` (config, switches,
seed, torch version, tensor names). Rust's ``cargo test`` compares against them without Python.

Naming inside a file: ``input.<name>``, ``param.<state-dict key>``, ``output.<name>``,
``grad.input.<name>``, ``grad.param.<key>``. Module cases use the loss sum(output * cotangent)
with ``input.cotangent`` stored; whole models use their own training loss (GMM NLL + prompt
loss). Models run in training mode (BatchNorm on batch statistics, codebook windows with
frozen slots) with dropout and drop-path set to 0, so the numbers are deterministic.
Everything is deterministic: ``--check`` regenerates into the output folder and compares
byte for byte with an existing golden folder.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import filecmp
import json
import sys
import warnings
from pathlib import Path
from typing import Callable

import torch
from safetensors.torch import save_file

from . import attention, codebook, gmm, temporal
from .config import ResolvedConfig, resolve
from .mode_approx import ModeApprox, reconstruct_delta
from .perception import CAMERAS, ResnetEncoder, SpatialSoftmax
from .policies import build_policy

SEED = 20261214
GENERATOR_COMMAND = "cd reference_py && python -m speci_ref.golden --out ../golden"


def deterministic(cfg: ResolvedConfig) -> ResolvedConfig:
    """The golden configs: dropout off everywhere (drop-path included)."""
    size = dataclasses.replace(cfg.size, dropout=0.0)
    return dataclasses.replace(cfg, size=size).with_switches(cp_mlp_dropout=0.0)


class Case:
    """Collects one case's tensors and metadata."""

    def __init__(self, name: str, description: str, cfg: ResolvedConfig | None, seed: int):
        self.name, self.description, self.cfg, self.seed = name, description, cfg, seed
        self.tensors: dict[str, torch.Tensor] = {}
        self.extra: dict = {}

    def put(self, prefix: str, items: dict[str, torch.Tensor]) -> None:
        for k, v in items.items():
            self.tensors[f"{prefix}{k}"] = v.detach().clone().contiguous()

    def manifest(self) -> dict:
        groups: dict[str, list[str]] = {}
        for key in self.tensors:
            group = key.split(".")[0] if not key.startswith("grad.") else ".".join(key.split(".")[:2])
            groups.setdefault(group, []).append(key)
        return {"file": f"{self.name}.safetensors", "description": self.description, "seed": self.seed,
                "config": self.cfg.to_dict() if self.cfg else None, "tensors": groups, **self.extra}


def rand(*shape: int, g: torch.Generator) -> torch.Tensor:
    return torch.randn(tuple(shape), generator=g)


def module_case(name: str, description: str, module: torch.nn.Module, inputs: dict[str, torch.Tensor],
                run: Callable[..., dict[str, torch.Tensor]], cfg: ResolvedConfig | None, seed: int) -> Case:
    """Forward `run(module, **inputs)`, loss = sum_k sum(out_k * cot_k), gradients wrt params and inputs."""
    case = Case(name, description, cfg, seed)
    case.put("param.", module.state_dict())
    leaves = {k: v.clone().requires_grad_(v.is_floating_point()) for k, v in inputs.items()}
    outputs = run(module, **leaves)
    g = torch.Generator().manual_seed(seed + 7)
    cots = {k: rand(*v.shape, g=g) for k, v in outputs.items() if v.is_floating_point() and v.requires_grad}
    loss = sum((outputs[k] * c).sum() for k, c in cots.items())
    params = dict(module.named_parameters())
    wrt = [*params.values(), *[v for v in leaves.values() if v.requires_grad]]
    grads = torch.autograd.grad(loss, wrt, allow_unused=True) if cots else [None] * len(wrt)
    names = [f"param.{k}" for k in params] + [f"input.{k}" for k, v in leaves.items() if v.requires_grad]
    case.put("input.", inputs)
    case.put("output.", outputs)
    case.put("input.cotangent.", cots)
    case.put("grad.", {n: (gr if gr is not None else torch.zeros_like(t)) for n, gr, t in zip(names, grads, wrt)})
    return case


# ---------------------------------------------------------------------------------------------
# module cases
# ---------------------------------------------------------------------------------------------

def perception_cases(cfg: ResolvedConfig) -> list[Case]:
    s = cfg.size
    g = torch.Generator().manual_seed(SEED)
    torch.manual_seed(SEED)
    enc = ResnetEncoder(s.image_size, s.resnet_width, s.text_dim, s.embed_size).train()
    x = torch.rand(3, 3, s.image_size, s.image_size, generator=g)
    lang = rand(3, s.text_dim, g=g)
    cases = [module_case("resnet_encoder", "ResNet-18 trunk to layer2 + FiLM after each block + spatial projection "
                         "(BatchNorm on batch statistics)", enc, {"x": x, "lang": lang},
                         lambda m, x, lang: {"y": m(x, lang)}, cfg, SEED)]
    torch.manual_seed(SEED + 1)
    ss = SpatialSoftmax(6, 4, 5, num_kp=3)
    cases.append(module_case("spatial_softmax", "spatial softmax on a non-square 4x5 map (pos_x = vertical)", ss,
                             {"x": rand(2, 6, 4, 5, g=g)}, lambda m, x: {"y": m(x)}, None, SEED + 1))
    return cases


def temporal_cases(cfg: ResolvedConfig) -> list[Case]:
    case = Case("temporal", "sinusoidal PE (base 10) and masks: block-causal, prompt misaligned/aligned/pooled", cfg, SEED)
    T, M, E = cfg.size.seq_len, 5, cfg.size.embed_size
    case.put("output.", {
        "position_encoding": temporal.SinusoidalPositionEncoding(E)(T),
        "block_causal_mask": temporal.block_causal_mask(T, M).to(torch.uint8),
        "prompt_mask_misaligned": temporal.prompt_mask(T, M, T * M, "misaligned").to(torch.uint8),
        "prompt_mask_aligned": temporal.prompt_mask(T, M, T * M, "aligned").to(torch.uint8),
        "prompt_mask_pooled": temporal.prompt_mask(T, M, 1, "aligned").to(torch.uint8),
    })
    return [case]


class _Holder(torch.nn.Module):
    """A module plus the ModeApprox it uses, so one state dict holds both."""

    def __init__(self, block: torch.nn.Module, ma: ModeApprox | None):
        super().__init__()
        self.block = block
        if ma is not None:
            self.ma = ma


def attention_cases(cfg: ResolvedConfig) -> list[Case]:
    s = cfg.size
    E, H, D, T, M = s.embed_size, s.num_heads, s.head_output_size, s.seq_len, 5
    N = T * M
    cases = []
    g = torch.Generator().manual_seed(SEED + 2)
    x = rand(2, N, E, g=g)
    for form in ("tucker", "cp", "none"):
        c = cfg.with_switches(ma_form=form if form != "none" else "tucker", ma_task_specific=False)
        torch.manual_seed(SEED + 3)
        ma = ModeApprox(c) if form != "none" else None
        if ma is not None:   # non-zero V so the CP branch is exercised (V = 0 is tested separately)
            torch.nn.init.normal_(ma.CP_V.weight, std=0.2)
        msa = _Holder(attention.SelfAttention(E, H, D, 0.0, ma), ma)
        cases.append(module_case(f"self_attention_{form}", f"MSA with fused qkv, block-causal mask, mode approx {form}",
                                 msa, {"x": x}, lambda m, x: {"y": m.block(x, temporal.block_causal_mask(T, M),
                                                                            getattr(m, "ma", None))}, c, SEED + 3))
        mca = _Holder(attention.PromptAttention(E, H, D, 0.0, ma), ma)
        for mask_kind in ("misaligned", "aligned"):
            pk, pv = rand(2, N, 1, E, g=g), rand(2, N, 1, E, g=g)
            mask = temporal.prompt_mask(T, M, N, mask_kind)
            cases.append(module_case(
                f"prompt_attention_{form}_{mask_kind}", f"MCA with per-token prefix, {mask_kind} prompt mask, "
                f"mode approx {form}", mca, {"x": x, "pk": pk, "pv": pv},
                lambda m, x, pk, pv, mask=mask: {"y": m.block(x, mask, getattr(m, "ma", None), (pk, pv))}, c, SEED + 3))
        if ma is not None:
            ff = _Holder(attention.ModeApproxFeedForward(E, 4 * E, 0.0, 0.0, ma), ma)
            cases.append(module_case(f"ff_mode_approx_{form}", f"CP-MLP with the code's index scramble, {form}", ff,
                                     {"x": x}, lambda m, x: {"y": m.block(x, m.ma)}, c, SEED + 3))
            case = Case(f"delta_w_{form}", f"reconstructed dW^T (n_w, E, E) of one attention factor, {form}", c, SEED + 3)
            case.put("param.", _Holder(msa.block, ma).state_dict())
            case.put("output.", {"delta_w": reconstruct_delta(ma, msa.block.CP_attention)})
            cases.append(case)
    ff = attention.FeedForward(E, s.mlp_hidden_size, 0.0)
    cases.append(module_case("ff_plain", "plain MLP (Linear, GELU, Linear)", ff, {"x": x}, lambda m, x: {"y": m(x)}, cfg, SEED))
    return cases


def codebook_cases(cfg: ResolvedConfig) -> list[Case]:
    g = torch.Generator().manual_seed(SEED + 4)
    draws: list[torch.Tensor] = []

    def draw(d: int) -> torch.Tensor:
        v = torch.randn(d, generator=g)
        draws.append(v)
        return v

    rows = torch.randn(9, 6, generator=g)
    out = codebook.gram_schmidt(rows, 3, 6, draw)
    gs = Case("gram_schmidt", "rows [3,6) re-initialised from the recorded draws, rows >= 6 zeroed", None, SEED + 4)
    gs.put("input.", {"rows": rows, "draws": torch.stack(draws)})
    gs.put("output.", {"rows": out})
    gs.extra = {"start": 3, "end": 6}
    q, k, a = rand(2, 5, 8, g=g), rand(7, 8, g=g), rand(7, 8, g=g)
    sel = module_case("select_top_c", "Eq. (5)-(6): cosine of (query * A) with K, top-3 softmax over 7 slots",
                      torch.nn.Module(), {"query": q, "keys": k, "attn": a},
                      lambda m, query, keys, attn: {"alpha": codebook.select_top_c(query, keys, attn, 3)}, None, SEED + 4)
    sel.extra = {"top_c": 3}
    pen = module_case("ortho_penalty", "mean((X X^T - I)^2)", torch.nn.Module(), {"x": rand(5, 8, g=g)},
                      lambda m, x: {"penalty": codebook.ortho_penalty(x)}, None, SEED + 4)
    return [gs, sel, pen]


def gmm_cases(cfg: ResolvedConfig) -> list[Case]:
    s = cfg.size
    g = torch.Generator().manual_seed(SEED + 5)
    torch.manual_seed(SEED + 5)
    head = gmm.GMMHead(s.embed_size, 7, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)

    def run(m, x, action):
        means, stds, logits = m(x)
        return {"means": means, "stds": stds, "logits": logits, "log_prob": gmm.gmm_log_prob(means, stds, logits, action),
                "nll": gmm.gmm_nll(means, stds, logits, action)}
    return [module_case("gmm_head", "GMM head (tanh means, softplus+min_std stds, logits) and NLL", head,
                        {"x": rand(2, 3, s.embed_size, g=g), "action": torch.rand(2, 3, 7, generator=g) * 2 - 1},
                        run, cfg, SEED + 5)]


# ---------------------------------------------------------------------------------------------
# whole models
# ---------------------------------------------------------------------------------------------

HOOKED = ("encoders.0", "encoders.1", "language_encoder", "extra_encoder", "temporal_transformer_skill",
          "temporal_transformer_action", "temporal_transformer", "spatial_transformer", "rnn", "policy_head")


def make_batch(cfg: ResolvedConfig, B: int, g: torch.Generator) -> dict:
    """A batch whose images are uint8 like the simulator's (stored as uint8; the model sees u8 / 255)."""
    s = cfg.size
    T, S = s.seq_len, s.image_size
    u8 = {cam: torch.randint(0, 256, (B, T, 3, S, S), generator=g, dtype=torch.uint8) for cam in CAMERAS}
    return {"obs_u8": u8, "joint_states": rand(B, T, 7, g=g), "gripper_states": rand(B, T, 2, g=g),
            "task_emb": rand(B, s.text_dim, g=g), "actions": torch.rand(B, T, 7, generator=g) * 2 - 1}


def _first(out):
    return out[0] if isinstance(out, tuple) else out


def expanded_policy(cfg: ResolvedConfig, seed: int, tasks: int):
    """The policy from `seed`, its codebook expanded for tasks 1..`tasks`, in training mode."""
    policy = build_policy(cfg, seed)
    for k in range(1, tasks + 1):
        policy.start_task(k)
    return policy.train()


# Inputs closer than this to a point where the gradient jumps (the forward tolerance at unit
# scale) are redrawn in the live cases: there the gradient is a matter of rounding. Live seed
# 312315 put one trunk activation at 4e-7, on one side of a ReLU's 0 in PyTorch and the other in
# Rust, and every gradient upstream of it differed by ~3e-2; live seed 255723 (resnet_encoder,
# batch 3) put two values of one max-pool window within rounding of each other, so the window's
# gradient went to a different input on each side (stem weight gradient off by 5.5e-2).
KINK_MARGIN = 1e-5


def _pool_gap(pool: torch.nn.MaxPool2d, x: torch.Tensor) -> float:
    """The smallest gap between the two largest values of any window of ``pool`` over ``x``
    (exact ties, ReLU's zeros, are broken the same way on both sides and do not count)."""
    pair = lambda v: v if isinstance(v, tuple) else (v, v)
    (kh, kw), (sh, sw), (ph, pw) = pair(pool.kernel_size), pair(pool.stride), pair(pool.padding)
    padded = torch.nn.functional.pad(x, (pw, pw, ph, ph), value=float("-inf"))
    windows = padded.unfold(2, kh, sh).unfold(3, kw, sw).flatten(-2)
    if windows.shape[-1] < 2:
        return float("inf")
    top = windows.topk(2, dim=-1).values
    gap = top[..., 0] - top[..., 1]
    gap = gap[(gap > 0) & torch.isfinite(gap)]
    return float(gap.min()) if gap.numel() else float("inf")


def relu_margin(module: torch.nn.Module, forward: Callable[[torch.nn.Module], object]) -> float:
    """The distance of ``forward`` to a kink of its gradient: the smallest |input| of any
    ``nn.ReLU`` and the smallest gap between a ``nn.MaxPool2d`` window's two largest values,
    run on a copy with the global RNG restored afterwards (BatchNorm statistics and dropout
    draws untouched)."""
    probe = copy.deepcopy(module)
    rng = torch.get_rng_state()
    margins: list[float] = []
    hooks = [m.register_forward_hook(lambda _m, inputs, _out: margins.append(float(inputs[0].abs().min())))
             for m in probe.modules() if isinstance(m, torch.nn.ReLU)]
    hooks += [m.register_forward_hook(lambda m, inputs, _out: margins.append(_pool_gap(m, inputs[0])))
              for m in probe.modules() if isinstance(m, torch.nn.MaxPool2d)]
    with torch.no_grad():
        forward(probe)
    for h in hooks:
        h.remove()
    torch.set_rng_state(rng)
    return min(margins, default=float("inf"))


def _batch_inputs(batch: dict) -> dict:
    """A `make_batch` batch as the policy's input dict (float images, no gradient leaves)."""
    obs = {cam: u8.float() / 255.0 for cam, u8 in batch["obs_u8"].items()}
    obs.update(joint_states=batch["joint_states"], gripper_states=batch["gripper_states"])
    return {"obs": obs, "task_emb": batch["task_emb"], "actions": batch["actions"]}


def model_case(name: str, cfg: ResolvedConfig, tasks: int, seed: int, batch_size: int = 2,
               init_state: dict[str, torch.Tensor] | None = None, avoid_kinks: bool = False) -> Case:
    """The whole policy after `tasks` codebook expansions: loss, hooked outputs, grads, then 3 act() steps.

    `init_state` (live parity: a state dict Rust built) replaces the seeded parameters, strictly.
    `avoid_kinks` (live parity) redraws a batch that comes within KINK_MARGIN of a gradient kink
    (a ReLU input near 0, a max-pool window's two largest values nearly equal).
    """
    policy = expanded_policy(cfg, seed, tasks)
    if init_state is not None:
        policy.load_state_dict(init_state, strict=True)
    case = Case(name, f"whole {cfg.policy} ({cfg.variant}), training loss after {tasks} codebook expansions; "
                "then 3 eval-mode act() steps (GMM parameters of the newest step)", cfg, seed)
    case.extra = {"tasks_expanded": tasks}
    case.put("param.", policy.state_dict())
    g = torch.Generator().manual_seed(seed + 11)
    batch = make_batch(cfg, batch_size, g)
    if avoid_kinks:
        # The golden cases keep their first draw, so golden/ stays bit-identical.
        for _ in range(16):
            if relu_margin(policy, lambda m: m.head_params(_batch_inputs(batch), train=True)) > KINK_MARGIN:
                break
            batch = make_batch(cfg, batch_size, g)
    # Gradients are taken wrt the low-dimensional inputs; the images' path is covered by the conv weights.
    leaves = {k: batch[k].clone().requires_grad_() for k in ("joint_states", "gripper_states", "task_emb")}
    hooked: dict[str, torch.Tensor] = {}
    handles = [m.register_forward_hook(lambda mod, i, o, n=n: hooked.__setitem__(n, _first(o)))
               for n, m in policy.named_modules() if n in HOOKED]
    b = _batch_inputs({**batch, **leaves})
    (means, stds, logits), aux = policy.head_params(b, train=True)
    nll = gmm.gmm_nll(means, stds, logits, b["actions"])
    loss = nll + aux
    for h in handles:
        h.remove()
    params = dict(policy.named_parameters())
    grads = torch.autograd.grad(loss, [*params.values(), *leaves.values()], allow_unused=True)
    names = [f"param.{k}" for k in params] + [f"input.{k}" for k in leaves]
    case.put("input.", {**leaves, **{f"{cam}_u8": u8 for cam, u8 in batch["obs_u8"].items()}, "actions": batch["actions"]})
    case.put("output.", {"loss": loss, "nll": nll, "prompt_loss": aux, "means": means, "stds": stds, "logits": logits,
                         **{f"hook.{k}": v for k, v in hooked.items()}})
    for i, alpha in enumerate(getattr(policy, "last_alphas", [])):
        case.put("output.", {f"alpha.{i}": alpha})
    case.put("grad.", {n: (gr if gr is not None else torch.zeros_like(t))
                       for n, gr, t in zip(names, grads, [*params.values(), *leaves.values()])})
    case.put("output.", {f"bn_after.{k}": v for k, v in policy.state_dict().items() if "running" in k})
    # Inference path: eval mode (BatchNorm running statistics, as updated by the forward above).
    policy.eval()
    policy.reset()
    steps = make_batch(cfg, batch_size, g)
    with torch.no_grad():
        for t in range(3):
            obs = {cam: u8[:, t].float() / 255.0 for cam, u8 in steps["obs_u8"].items()}
            obs.update(joint_states=steps["joint_states"][:, t], gripper_states=steps["gripper_states"][:, t])
            m, sd, lg = policy.step_head_params(obs, steps["task_emb"])
            case.put("output.", {f"act.{t}.means": m, f"act.{t}.stds": sd, f"act.{t}.logits": lg})
    case.put("input.", {**{f"act.{cam}_u8": u8[:, :3] for cam, u8 in steps["obs_u8"].items()},
                        "act.joint_states": steps["joint_states"][:, :3], "act.gripper_states": steps["gripper_states"][:, :3],
                        "act.task_emb": steps["task_emb"]})
    return case


TRAIN_STEPS = 20
TRACKED = ("CP_U.weight", "prompt.e_p_0", "policy_head.logits_layer.weight", "encoders.0.resnet18_base.0.weight")


def _train(policy, batches: list[dict], dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """TRAIN_STEPS steps (train.py settings, lr 1e-3) on `batches` in turn, in `dtype`: per-step
    loss and pre-clipping gradient norm, and the tracked parameters' final values, as f32."""
    from .train import make_optimizer, train_step
    opt = make_optimizer(policy, lr=1e-3)
    losses, norms = [], []
    for step in range(TRAIN_STEPS):
        raw = batches[step % 2]
        obs = {cam: u8.to(dtype) / 255.0 for cam, u8 in raw["obs_u8"].items()}
        obs.update(joint_states=raw["joint_states"].to(dtype), gripper_states=raw["gripper_states"].to(dtype))
        loss, norm = train_step(policy, opt, {"obs": obs, "task_emb": raw["task_emb"].to(dtype), "actions": raw["actions"].to(dtype)})
        losses.append(loss)
        norms.append(norm)
    sd = policy.state_dict()
    return {"losses": torch.tensor(losses, dtype=torch.float32), "grad_norms": torch.tensor(norms, dtype=torch.float32),
            **{f"final.{k}": sd[k].float() for k in TRACKED}}


def _exact_run(policy, batches: list[dict]) -> dict[str, torch.Tensor]:
    """The same steps in float64 (tensors created inside the model too): the exact trajectory
    up to f64 rounding, rounded to f32 for storage. It arbitrates the training comparison
    (src/verify/parity/case.rs, `Case::check_training_series` / `check_training_tensor`): 20 Adam steps
    amplify f32 rounding wherever a gradient element is mostly cancellation (Adam divides by
    sqrt(v)), so at some seeds PyTorch's own f32 run is 1e-4..1e-3 off this one (stem conv
    weights; the official gradient norm)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        return _train(policy.double(), batches, torch.float64)
    finally:
        torch.set_default_dtype(previous)


def _control_run(policy, batches: list[dict]) -> dict[str, torch.Tensor]:
    """The same f32 steps with oneDNN off (PyTorch's native convolutions: another summation
    order): how far PyTorch's f32 training is from itself, for `speci parity --seeds`."""
    with warnings.catch_warnings():
        # torch's flags() context re-sets every oneDNN flag and warns about TF32 on Intel GPUs.
        warnings.filterwarnings("ignore", message="TF32 acceleration on top of oneDNN")
        with torch.backends.mkldnn.flags(enabled=False):
            return _train(policy, batches, torch.float32)


def training_case(name: str, cfg: ResolvedConfig, tasks: int, init_case: str, seed: int = SEED,
                  batch_size: int = 2, init_state: dict[str, torch.Tensor] | None = None, control: bool = False) -> Case:
    """20 AdamW steps (train.py settings, lr 1e-3 so parameters visibly move) on two alternating
    batches, in f32 (`output.*`) and, from the same start, in f64 (`exact.*`, see `_exact_run`);
    with `control`, also in f32 without oneDNN (`control.*`, see `_control_run`).

    The initial state dict is the one stored in `init_case` (same config, seed and expansions),
    or `init_state` (loaded strictly) when given.
    """
    policy = expanded_policy(cfg, seed, tasks)
    if init_state is not None:
        policy.load_state_dict(init_state, strict=True)
    start = copy.deepcopy(policy)
    case = Case(name, f"{TRAIN_STEPS} AdamW steps of the whole tiny SPECI ({cfg.variant}) after {tasks} expansions: "
                "loss and pre-clipping grad norm per step, final values of tracked parameters; the same in float64", cfg, seed)
    case.extra = {"init_case": init_case, "steps": TRAIN_STEPS, "lr": 1e-3, "tasks_expanded": tasks,
                  "batch_order": "batch0, batch1, batch0, ..."}
    g = torch.Generator().manual_seed(seed + 23)
    batches = [make_batch(cfg, batch_size, g) for _ in range(2)]
    outputs = _train(policy, batches, torch.float32)
    for i, raw in enumerate(batches):
        case.put(f"input.batch{i}.", {**{f"{c}_u8": u for c, u in raw["obs_u8"].items()},
                                      **{k: raw[k] for k in ("joint_states", "gripper_states", "task_emb", "actions")}})
    case.put("output.", outputs)
    if control:
        case.put("control.", _control_run(copy.deepcopy(start), batches))
    case.put("exact.", _exact_run(start, batches))
    return case


def all_cases() -> list[Case]:
    cases: list[Case] = []
    for variant in ("paper", "official"):
        cfg = deterministic(resolve("speci", "tiny", variant))
        for tasks in (0, 1, 2):
            cases.append(model_case(f"speci_{variant}_task{tasks}", cfg, tasks, SEED))
    base = deterministic(resolve("speci", "tiny", "official"))
    cases += perception_cases(base) + temporal_cases(base) + attention_cases(base) + codebook_cases(base) + gmm_cases(base)
    for variant, tasks in (("paper", 0), ("paper", 1), ("official", 0)):
        cfg = deterministic(resolve("speci", "tiny", variant))
        cases.append(training_case(f"train_{variant}_task{tasks}", cfg, tasks, f"speci_{variant}_task{tasks}"))
    for policy in ("resnet_t", "resnet_rnn", "vit_t"):
        cases.append(model_case(f"{policy}", deterministic(resolve(policy, "tiny", "paper")), 0, SEED))
    from .lifelong import lifelong_cases
    cases += lifelong_cases(deterministic(resolve("speci", "tiny", "paper")), SEED)
    return cases


def write(out: Path) -> dict:
    """Generate every case into `out`. One thread: the bits must not depend on the machine's core count."""
    out.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cases = all_cases()
    finally:
        torch.set_num_threads(threads)
    manifest = {"generator": GENERATOR_COMMAND, "torch_version": torch.__version__, "seed": SEED,
                "dtype": "float32", "cpu_capability": torch.backends.cpu.get_cpu_capability(), "cases": {}}
    for case in cases:
        save_file(case.tensors, str(out / f"{case.name}.safetensors"), metadata={"case": case.name})
        manifest["cases"][case.name] = case.manifest()
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    (out / "configs.json").write_text(json.dumps(resolved_configs(), indent=1, sort_keys=True) + "\n")
    return manifest


def resolved_configs() -> dict:
    """Every policy x size x variant as Python resolves it; Rust's config tests must agree exactly."""
    from .config import POLICIES, SIZES, VARIANTS
    return {f"{p}/{s}/{v}": resolve(p, s, v).to_dict() for p in POLICIES for s in SIZES for v in VARIANTS}


# Across machines whose CPUs make torch pick other kernels (AVX2 vs AVX-512: a different summation
# order in GEMMs and reductions), a fresh generation can only agree to rounding: then every tensor
# must be within the project's f32 parity contract (architecture.md: forward 1e-5, gradients 1e-4
# at unit scale); the looser gradient bound, relative to max(1, |x|), covers both. On a machine of
# the same capability the files must be identical byte for byte.
CROSS_CPU_TOL = 1e-4


def cpu_capability(folder: Path) -> str | None:
    """The `cpu_capability` a golden folder's manifest records (None for folders made before it did)."""
    try:
        return json.loads((folder / "manifest.json").read_text()).get("cpu_capability")
    except (OSError, ValueError):
        return None


def check(out: Path, reference: Path) -> list[str]:
    """Files that differ (or are missing) between a fresh generation `out` and `reference`:
    byte for byte when both were made with the same torch CPU capability, else within
    CROSS_CPU_TOL (tensors) and exactly (everything but the manifest's capability)."""
    names = sorted({p.name for p in out.iterdir()} | {p.name for p in reference.iterdir()})
    same_cpu = cpu_capability(out) == cpu_capability(reference)
    def agrees(n: str) -> bool:
        a, b = out / n, reference / n
        if not (a.exists() and b.exists()):
            return False
        if filecmp.cmp(a, b, shallow=False):
            return True
        if same_cpu:
            return False
        if n == "manifest.json":
            strip = lambda f: {k: v for k, v in json.loads(f.read_text()).items() if k != "cpu_capability"}
            return strip(a) == strip(b)
        if not n.endswith(".safetensors"):
            return False
        return max_scaled_difference(a, b) <= CROSS_CPU_TOL
    return [n for n in names if not agrees(n)]


def max_scaled_difference(a: Path, b: Path) -> float:
    """max |x - y| / max(1, |y|) over every tensor of two safetensors files (inf if keys, shapes or
    dtypes differ)."""
    from safetensors.torch import load_file
    ta, tb = load_file(str(a)), load_file(str(b))
    if ta.keys() != tb.keys():
        return float("inf")
    worst = 0.0
    for k, y in tb.items():
        x = ta[k]
        if x.shape != y.shape or x.dtype != y.dtype:
            return float("inf")
        if not x.is_floating_point():
            if not torch.equal(x, y):
                return float("inf")
            continue
        if x.numel():
            scaled = (x.double() - y.double()).abs() / y.double().abs().clamp(min=1.0)
            worst = max(worst, scaled.max().item())
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="folder to write the golden files into")
    ap.add_argument("--check", type=Path, help="compare the fresh files byte for byte with this folder")
    args = ap.parse_args()
    manifest = write(args.out)
    size = sum(p.stat().st_size for p in args.out.iterdir())
    print(f"golden: {len(manifest['cases'])} cases, {size / 1e6:.2f} MB in {args.out}")
    if args.check:
        diff = check(args.out, args.check)
        if diff:
            sys.exit(f"golden: {len(diff)} files differ from {args.check}: {', '.join(diff[:10])}")
        theirs, ours = cpu_capability(args.check), cpu_capability(args.out)
        if theirs == ours:
            print(f"golden: identical to {args.check} (torch CPU capability {ours})")
        else:
            print(f"golden: {args.check} was made with torch CPU capability {theirs}, this machine has "
                  f"{ours}: every tensor agrees within {CROSS_CPU_TOL} (relative to max(1, |x|))")


if __name__ == "__main__":
    main()
