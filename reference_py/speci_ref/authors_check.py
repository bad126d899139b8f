"""Compare the ``official`` variant with the authors' own modules (not run in CI).

    python -m speci_ref.authors_check --authors-repo PATH [--tasks 0 1 2]

PATH is a checkout (or bare git dir) of github.com/Triumphant-strain/SPECI (commit 3b5bdea).
Their code imports robomimic, einops and torchvision; this harness supplies small stand-ins for
robomimic's two tensor helpers, the augmentation classes (identity) and torchvision's
``resnet18`` (built from our BasicBlock, which has torchvision's parameter names), loads our
state dict into their ``BCHierarchicalTransformerCPPromptPolicy`` at paper size (E = 384,
R = 16, pool 100, CLIP width 512) with ``strict=True``, and compares the loss (GMM NLL +
prompt loss) and every gradient in eval and in training mode (dropout set to 0), after 0, 1
and 2 codebook expansions. Their ``.cuda()`` calls are redirected to the CPU.
"""
from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

SOURCES = {
    "libero/lifelong/models/modules": ["transformer_modules", "rgb_modules", "language_modules"],
    "libero/lifelong/models": ["policy_head", "base_policy", "bc_hierarchical_transformer_cp_prompt_policy"],
}
STUB_TENSOR_UTILS = '''
def join_dimensions(x, begin, end):
    s = x.shape
    return x.reshape(*s[:begin], -1, *s[end + 1:])
def time_distributed(x, fn):
    B, T = x.shape[:2]
    out = fn(x.reshape(B * T, *x.shape[2:]))
    if isinstance(out, tuple):
        return tuple(o.reshape(B, T, *o.shape[1:]) for o in out)
    return out.reshape(B, T, *out.shape[1:])
'''
STUB_AUG = '''
import torch.nn as nn
class IdentityAug(nn.Module):
    def __init__(self, *a, **k): super().__init__()
    def forward(self, x): return x
TranslationAug = ImgColorJitterAug = ImgColorJitterGroupAug = BatchWiseImgColorJitterAug = IdentityAug
class DataAugGroup(nn.Module):
    def __init__(self, augs): super().__init__(); self.aug_layer = nn.Sequential(*augs)
    def forward(self, x): return x
'''
STUB_TORCHVISION = '''
import types, torch.nn as nn
from speci_ref.perception import BasicBlock
def resnet18(pretrained=False):
    r = nn.Module()
    r.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False); r.bn1 = nn.BatchNorm2d(64); r.relu = nn.ReLU(); r.maxpool = nn.MaxPool2d(3, 2, 1)
    r.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
    r.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
    r.layer3 = nn.Identity(); r.layer4 = nn.Identity(); r.avgpool = nn.Identity(); r.fc = nn.Identity()
    return r
models = types.SimpleNamespace(resnet18=resnet18)
'''


class AttrDict(dict):
    """The attribute-and-item access the authors' code expects of its config."""

    def __getattr__(self, key):
        return self[key]

    def __setattr__(self, key, value):
        self[key] = value


def attr(x):
    return AttrDict({k: attr(v) for k, v in x.items()}) if isinstance(x, dict) else x


def read_source(repo: Path, rel: str) -> str:
    if (repo / rel).exists():
        return (repo / rel).read_text()
    return subprocess.run(["git", "-C", str(repo), "show", f"HEAD:{rel}"], check=True, capture_output=True, text=True).stdout


def build_package(repo: Path, root: Path) -> None:
    for folder, names in SOURCES.items():
        (root / folder).mkdir(parents=True, exist_ok=True)
        for name in names:
            (root / folder / f"{name}.py").write_text(read_source(repo, f"{folder}/{name}.py"))
    for pkg in ("libero", "libero/lifelong", "libero/lifelong/models", "libero/lifelong/models/modules",
                "robomimic", "robomimic/utils", "torchvision"):
        (root / pkg).mkdir(parents=True, exist_ok=True)
        (root / pkg / "__init__.py").touch()
    (root / "robomimic/utils/tensor_utils.py").write_text(STUB_TENSOR_UTILS)
    (root / "libero/lifelong/models/modules/data_augmentation.py").write_text(STUB_AUG)
    (root / "torchvision/__init__.py").write_text(STUB_TORCHVISION)


def authors_config() -> AttrDict:
    policy = {"embed_size": 384, "key_size": 384, "n_tasks": 10, "R": 16, "transformer_num_layers": 4,
              "transformer_num_heads": 6, "transformer_head_output_size": 64, "transformer_mlp_hidden_size": 1536,
              "transformer_dropout": 0.1, "transformer_max_seq_len": 10, "prompt_param": [100, 2, 0.1],
              "extra_num_layers": 0, "extra_hidden_size": 128,
              "color_aug": {"network": "IdentityAug", "network_kwargs": {}},
              "translation_aug": {"network": "IdentityAug", "network_kwargs": {}},
              "image_encoder": {"network": "ResnetEncoder", "network_kwargs": {
                  "pretrained": False, "freeze": False, "remove_layer_num": 4, "no_stride": False, "language_fusion": "film"}},
              "language_encoder": {"network": "MLPEncoder",
                                   "network_kwargs": {"input_size": 512, "hidden_size": 128, "num_layers": 1}},
              "temporal_position_encoding": {"network": "SinusoidalPositionEncoding",
                                             "network_kwargs": {"inv_freq_factor": 10, "factor_ratio": None}},
              "policy_head": {"network": "GMMHead", "loss_kwargs": {"loss_coef": 1.0}, "network_kwargs": {
                  "hidden_size": 1024, "num_layers": 2, "min_std": 0.0001, "num_modes": 5, "low_eval_noise": False,
                  "activation": "softplus"}}}
    return attr({"device": "cpu", "policy": policy,
                 "data": {"use_joint": True, "use_gripper": True, "use_ee": False,
                          "obs": {"modality": {"rgb": ["agentview_rgb", "eye_in_hand_rgb"]}}}})


SHAPE_META = {"all_shapes": {"agentview_rgb": (3, 128, 128), "eye_in_hand_rgb": (3, 128, 128),
                             "gripper_states": (2,), "joint_states": (7,)}, "ac_dim": 7}


def zero_dropout(model: torch.nn.Module) -> None:
    for mod in model.modules():
        if isinstance(mod, torch.nn.Dropout):
            mod.p = 0.0
        if hasattr(mod, "drop_prob"):
            mod.drop_prob = 0.0
        if type(mod).__name__ == "DropPath" and hasattr(mod, "p"):
            mod.p = 0.0


def compare(tasks: int) -> list[str]:
    from libero.lifelong.models.bc_hierarchical_transformer_cp_prompt_policy import BCHierarchicalTransformerCPPromptPolicy

    from .config import resolve
    from .gmm import gmm_log_prob
    from .policies.speci import SpeciPolicy
    cfg = resolve("speci", "paper", "official")
    cfg = dataclasses.replace(cfg, size=dataclasses.replace(cfg.size, text_dim=512))
    ours = SpeciPolicy(cfg, 0)
    theirs = BCHierarchicalTransformerCPPromptPolicy(authors_config(), SHAPE_META)
    for k in range(1, tasks + 1):
        ours.start_task(k)
    with torch.no_grad():
        torch.nn.init.normal_(ours.CP_V.weight, std=0.05)   # non-zero V: exercise every CP branch
    theirs.load_state_dict(ours.state_dict(), strict=True)
    theirs.prompt.task_count = tasks
    g = torch.Generator().manual_seed(0)
    B, T = 2, 10
    obs = {"agentview_rgb": torch.rand(B, T, 3, 128, 128, generator=g),
           "eye_in_hand_rgb": torch.rand(B, T, 3, 128, 128, generator=g),
           "joint_states": torch.randn(B, T, 7, generator=g), "gripper_states": torch.randn(B, T, 2, generator=g)}
    data = {"obs": obs, "task_emb": torch.randn(B, 512, generator=g), "actions": torch.rand(B, T, 7, generator=g) * 2 - 1}
    lines = []
    for mode in ("eval", "train"):
        for m in (ours, theirs):
            m.train(mode == "train")
            zero_dropout(m)
            m.zero_grad()
        dist, ploss = theirs(data)
        loss_theirs = -dist.log_prob(data["actions"]).mean() + ploss.sum()
        (mu, sd, lg), aux = ours.head_params(data, train=mode == "train")
        loss_ours = -gmm_log_prob(mu, sd, lg, data["actions"]).mean() + aux
        loss_theirs.backward()
        loss_ours.backward()
        pt, po = theirs.state_dict(keep_vars=True), ours.state_dict(keep_vars=True)
        diffs = [((pt[k].grad - po[k].grad).abs().max().item(), k) for k in po
                 if po[k].grad is not None and pt[k].grad is not None]
        mismatched = [k for k in po if (po[k].grad is None) != (pt[k].grad is None)]
        worst = max(diffs)
        lines.append(f"tasks={tasks} {mode:5s}: loss theirs {loss_theirs.item():.6f} ours {loss_ours.item():.6f} "
                     f"|diff| {abs(loss_theirs.item() - loss_ours.item()):.1e}; prompt loss {ploss.sum().item():.4f} vs "
                     f"{aux.item():.4f}; max |grad diff| {worst[0]:.1e} ({worst[1]}); grads present in one only: {len(mismatched)}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description="Compare the official variant with the authors' SPECI modules")
    ap.add_argument("--authors-repo", type=Path, required=True)
    ap.add_argument("--tasks", type=int, nargs="*", default=[0, 1, 2])
    args = ap.parse_args()
    torch.Tensor.cuda = lambda self, *a, **k: self.clone()   # their ortho penalty and prompt loss call .cuda()
    with tempfile.TemporaryDirectory() as tmp:
        build_package(args.authors_repo, Path(tmp))
        sys.path.insert(0, tmp)
        for t in args.tasks:
            for line in compare(t):
                print(line)


if __name__ == "__main__":
    main()
