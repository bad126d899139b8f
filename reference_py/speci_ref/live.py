"""Live parity: the cases of :mod:`speci_ref.golden`, built on demand for drawn shapes and seeds.

Rust calls :func:`case` through pyo3 (``src/verify/python.rs``, ``src/verify/parity/live.rs``) with a JSON-like
``args`` dict and a dict of tensors; it gets back the case's tensors, named exactly as in the golden
files (``input.*``, ``param.*``, ``output.*``, ``input.cotangent.*``, ``grad.*``), and its metadata
(resolved config, the args). ``args["kind"]`` picks the case:

* modules: ``resnet_encoder``, ``spatial_softmax``, ``self_attention``, ``prompt_attention``,
  ``ff_mode_approx``, ``ff_plain``, ``delta_w``, ``temporal``, ``gram_schmidt``, ``select_top_c``,
  ``ortho_penalty``, ``gmm_head``;
* whole policies: ``model`` (SPECI after ``tasks`` expansions, or a baseline), optionally from a
  state dict Rust initialised (``param.*`` in the tensors, loaded strictly);
* ``lifelong``: two tasks of one lifelong algorithm through the reference's hooks
  (:mod:`speci_ref.lifelong`);
* ``train``: 20 AdamW steps of the whole SPECI, with the initial state dict (``param.*``) added;
  the same steps in float64 (``exact.*``) and, with ``args["control"]``, in f32 without oneDNN
  (``control.*``).

Shapes come from ``args["size"]`` (overrides of the tiny preset, validated like a file) and the
kind's own fields. Torch runs on one thread, as in golden.py, so the bits do not depend on the
machine.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import torch

from . import attention, codebook, gmm, temporal
from .config import ResolvedConfig, resolve
from .golden import (KINK_MARGIN, Case, _Holder, deterministic, expanded_policy, model_case, module_case, rand, relu_margin,
                     training_case)
from .mode_approx import ModeApprox, reconstruct_delta
from .perception import ResnetEncoder, SpatialSoftmax

TOKENS_PER_STEP = 5


def config(args: dict) -> ResolvedConfig:
    """tiny `args["policy"]` (default speci) in `args["variant"]` (default official), dropout off,
    with the size overrides `args["size"]`, the switch overrides `args["switches"]` and the
    Table III ablation `args["ablation"]` applied and validated."""
    cfg = deterministic(resolve(args.get("policy", "speci"), "tiny", args.get("variant", "official")))
    size = dataclasses.replace(cfg.size, **args.get("size", {}))
    size.validate(Path("<live args>"))
    cfg = dataclasses.replace(cfg, size=size)
    for field in ("switches", "ablation"):
        changes = args.get(field, {})
        if not isinstance(changes, dict):
            raise ValueError(f"live args: field `{field}`: expected a table of overrides, got {changes!r}")
        known = {f.name for f in dataclasses.fields(getattr(cfg, field))}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValueError(f"live args: field `{field}`: unknown {', '.join(unknown)}; expected some of {', '.join(sorted(known))}")
        if field == "ablation" and not all(isinstance(v, bool) for v in changes.values()):
            raise ValueError(f"live args: field `ablation`: expected true / false values, got {changes!r}")
        cfg = getattr(cfg, f"with_{field}")(**changes)
    return cfg


def _params(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor] | None:
    state = {k[len("param."):]: v for k, v in tensors.items() if k.startswith("param.")}
    return state or None


def _gen(args: dict, offset: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(int(args["seed"]) + offset)


# ---------------------------------------------------------------------------------------------
# modules
# ---------------------------------------------------------------------------------------------

def resnet_encoder(args: dict, tensors: dict) -> Case:
    cfg = config(args)
    s, g = cfg.size, _gen(args)
    torch.manual_seed(args["seed"])
    enc = ResnetEncoder(s.image_size, s.resnet_width, s.text_dim, s.embed_size).train()
    # Draws until no ReLU input lies within KINK_MARGIN of 0 and no max-pool window holds a
    # near-tie (the first draw almost always).
    for _ in range(16):
        x = torch.rand(args["batch"], 3, s.image_size, s.image_size, generator=g)
        lang = rand(args["batch"], s.text_dim, g=g)
        if relu_margin(enc, lambda m: m(x, lang)) > KINK_MARGIN:
            break
    return module_case("resnet_encoder", "ResNet trunk + FiLM", enc, {"x": x, "lang": lang},
                       lambda m, x, lang: {"y": m(x, lang)}, cfg, args["seed"])


def spatial_softmax(args: dict, tensors: dict) -> Case:
    torch.manual_seed(args["seed"])
    c, h, w = args["channels"], args["height"], args["width"]
    ss = SpatialSoftmax(c, h, w, num_kp=args["num_kp"])
    x = rand(args["batch"], c, h, w, g=_gen(args))
    return module_case("spatial_softmax", "spatial softmax", ss, {"x": x}, lambda m, x: {"y": m(x)}, None, args["seed"])


def _attention_setup(args: dict):
    """(config, mode approximation or None, input x) of an attention case with form `args["form"]`."""
    form = args["form"]
    cfg = config(args).with_switches(ma_form=form if form != "none" else "tucker", ma_task_specific=False)
    s = cfg.size
    g = _gen(args)
    x = rand(args.get("batch", 1), s.seq_len * TOKENS_PER_STEP, s.embed_size, g=g)  # delta_w has no input
    torch.manual_seed(args["seed"] + 1)
    ma = ModeApprox(cfg) if form != "none" else None
    if ma is not None:  # non-zero V so the CP branch is exercised
        torch.nn.init.normal_(ma.CP_V.weight, std=0.2)
    return cfg, ma, x, g


def _dims(cfg: ResolvedConfig) -> tuple[int, int, int]:
    return cfg.size.embed_size, cfg.size.num_heads, cfg.size.head_output_size


def self_attention(args: dict, tensors: dict) -> Case:
    cfg, ma, x, _ = _attention_setup(args)
    E, H, D = _dims(cfg)
    T = cfg.size.seq_len
    msa = _Holder(attention.SelfAttention(E, H, D, 0.0, ma), ma)
    return module_case("self_attention", "MSA, block-causal mask", msa, {"x": x},
                       lambda m, x: {"y": m.block(x, temporal.block_causal_mask(T, TOKENS_PER_STEP), getattr(m, "ma", None))},
                       cfg, args["seed"])


def prompt_attention(args: dict, tensors: dict) -> Case:
    cfg, ma, x, g = _attention_setup(args)
    E, H, D = _dims(cfg)
    T = cfg.size.seq_len
    N = T * TOKENS_PER_STEP
    mca = _Holder(attention.PromptAttention(E, H, D, 0.0, ma), ma)
    pk, pv = rand(args["batch"], N, 1, E, g=g), rand(args["batch"], N, 1, E, g=g)
    mask = temporal.prompt_mask(T, TOKENS_PER_STEP, N, args["mask"])
    return module_case("prompt_attention", "MCA with per-token prefix", mca, {"x": x, "pk": pk, "pv": pv},
                       lambda m, x, pk, pv: {"y": m.block(x, mask, getattr(m, "ma", None), (pk, pv))}, cfg, args["seed"])


def ff_mode_approx(args: dict, tensors: dict) -> Case:
    cfg, ma, x, _ = _attention_setup(args)
    E = cfg.size.embed_size
    ff = _Holder(attention.ModeApproxFeedForward(E, 4 * E, 0.0, 0.0, ma), ma)
    return module_case("ff_mode_approx", "CP-MLP", ff, {"x": x}, lambda m, x: {"y": m.block(x, m.ma)}, cfg, args["seed"])


def ff_plain(args: dict, tensors: dict) -> Case:
    cfg = config(args)
    s = cfg.size
    torch.manual_seed(args["seed"])
    ff = attention.FeedForward(s.embed_size, s.mlp_hidden_size, 0.0)
    x = rand(args["batch"], s.seq_len * TOKENS_PER_STEP, s.embed_size, g=_gen(args))
    return module_case("ff_plain", "plain MLP", ff, {"x": x}, lambda m, x: {"y": m(x)}, cfg, args["seed"])


def delta_w(args: dict, tensors: dict) -> Case:
    cfg, ma, _, _ = _attention_setup(args)
    E, H, D = _dims(cfg)
    msa = attention.SelfAttention(E, H, D, 0.0, ma)
    case = Case("delta_w", "reconstructed dW^T of one attention factor", cfg, args["seed"])
    case.put("param.", _Holder(msa, ma).state_dict())
    case.put("output.", {"delta_w": reconstruct_delta(ma, msa.CP_attention)})
    return case


def temporal_masks(args: dict, tensors: dict) -> Case:
    cfg = config(args)
    T, M, E = cfg.size.seq_len, TOKENS_PER_STEP, cfg.size.embed_size
    case = Case("temporal", "sinusoidal PE and masks", cfg, args["seed"])
    case.put("output.", {
        "position_encoding": temporal.SinusoidalPositionEncoding(E)(T),
        "block_causal_mask": temporal.block_causal_mask(T, M).to(torch.uint8),
        "prompt_mask_misaligned": temporal.prompt_mask(T, M, T * M, "misaligned").to(torch.uint8),
        "prompt_mask_aligned": temporal.prompt_mask(T, M, T * M, "aligned").to(torch.uint8),
        "prompt_mask_pooled": temporal.prompt_mask(T, M, 1, "aligned").to(torch.uint8),
    })
    return case


def gram_schmidt(args: dict, tensors: dict) -> Case:
    g = _gen(args)
    draws: list[torch.Tensor] = []

    def draw(d: int) -> torch.Tensor:
        v = torch.randn(d, generator=g)
        draws.append(v)
        return v

    rows = torch.randn(args["rows"], args["cols"], generator=g)
    out = codebook.gram_schmidt(rows, args["start"], args["end"], draw)
    case = Case("gram_schmidt", "Gram-Schmidt re-initialisation of rows [start, end)", None, args["seed"])
    case.put("input.", {"rows": rows, "draws": torch.stack(draws) if draws else torch.zeros(0, args["cols"])})
    case.put("output.", {"rows": out})
    return case


def select_top_c(args: dict, tensors: dict) -> Case:
    g = _gen(args)
    b, n, slots, d = args["batch"], args["tokens"], args["slots"], args["dim"]
    q, k, a = rand(b, n, d, g=g), rand(slots, d, g=g), rand(slots, d, g=g)
    if args.get("ties") and slots >= 2:  # a duplicated slot: equal similarities, torch's topk order decides
        k[1], a[1] = k[0], a[0]
    return module_case("select_top_c", "Eq. (5)-(6) top-C selection", torch.nn.Module(), {"query": q, "keys": k, "attn": a},
                       lambda m, query, keys, attn: {"alpha": codebook.select_top_c(query, keys, attn, args["top_c"])},
                       None, args["seed"])


def ortho_penalty(args: dict, tensors: dict) -> Case:
    x = rand(args["rows"], args["dim"], g=_gen(args))
    return module_case("ortho_penalty", "mean((X X^T - I)^2)", torch.nn.Module(), {"x": x},
                       lambda m, x: {"penalty": codebook.ortho_penalty(x)}, None, args["seed"])


def gmm_head(args: dict, tensors: dict) -> Case:
    cfg = config(args)
    s, g = cfg.size, _gen(args)
    torch.manual_seed(args["seed"])
    head = gmm.GMMHead(s.embed_size, 7, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)

    def run(m, x, action):
        means, stds, logits = m(x)
        return {"means": means, "stds": stds, "logits": logits, "log_prob": gmm.gmm_log_prob(means, stds, logits, action),
                "nll": gmm.gmm_nll(means, stds, logits, action)}
    b, t = args["batch"], s.seq_len
    return module_case("gmm_head", "GMM head and NLL", head,
                       {"x": rand(b, t, s.embed_size, g=g), "action": torch.rand(b, t, 7, generator=g) * 2 - 1},
                       run, cfg, args["seed"])


# ---------------------------------------------------------------------------------------------
# whole policies and training
# ---------------------------------------------------------------------------------------------

def model(args: dict, tensors: dict) -> Case:
    cfg = config(args)
    return model_case(cfg.policy, cfg, args.get("tasks", 0), args["seed"], args["batch"], _params(tensors), avoid_kinks=True)


def train(args: dict, tensors: dict) -> Case:
    cfg = config(args)
    tasks = args.get("tasks", 0)
    # One initial state dict for both the training and the case (Rust starts from `param.*`).
    init = {k: v.clone() for k, v in expanded_policy(cfg, args["seed"], tasks).state_dict().items()}
    case = training_case("train", cfg, tasks, "<live>", args["seed"], args["batch"], init, bool(args.get("control")))
    case.put("param.", init)
    return case


def lifelong(args: dict, tensors: dict) -> Case:
    """Two tasks of `args["algo"]` through the reference's hooks (speci_ref/lifelong.py), from
    the seeded start (stored as ``param.*``)."""
    from .lifelong import lifelong_case
    return lifelong_case("lifelong", config(args), args["algo"], args["seed"], batch_size=args["batch"])


KINDS: dict[str, Callable[[dict, dict], Case]] = {
    "resnet_encoder": resnet_encoder, "spatial_softmax": spatial_softmax, "self_attention": self_attention,
    "prompt_attention": prompt_attention, "ff_mode_approx": ff_mode_approx, "ff_plain": ff_plain,
    "delta_w": delta_w, "temporal": temporal_masks, "gram_schmidt": gram_schmidt, "select_top_c": select_top_c,
    "ortho_penalty": ortho_penalty, "gmm_head": gmm_head, "model": model, "train": train,
    "lifelong": lifelong,
}


def case(args: dict[str, Any], tensors: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict]:
    """Build the case `args["kind"]`; returns (its tensors, {"config", "args", ...manifest extras})."""
    kind = args.get("kind")
    if kind not in KINDS:
        raise ValueError(f"live args: field `kind`: expected one of {', '.join(KINDS)}, got {kind!r}")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        built = KINDS[kind](args, tensors)
    finally:
        torch.set_num_threads(threads)
    meta = {"config": built.cfg.to_dict() if built.cfg else None, "args": args, **built.extra}
    return built.tensors, meta
