"""Multimodal perception and fusion (paper Sec. III-B; reference_spec.md §2.2-2.4).

Per camera a ResNet-18 trunk (conv1, bn1, relu, maxpool, layer1, layer2) with FiLM after each
of its four BasicBlocks, h <- (1 + gamma) h + beta from the raw text embedding, then a spatial
softmax over keypoints and a Linear to E. The language token is a Linear of the frozen text
embedding; joint and gripper states get one Linear each. Token order per step:
[lang, joint, gripper, agentview, eye_in_hand]. Names follow the authors' state dict.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import ResolvedConfig

CAMERAS = ("agentview_rgb", "eye_in_hand_rgb")
PROPRIO = (("joint_states", 7), ("gripper_states", 2))


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock (same attribute names, so state dicts line up)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=False)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


def resnet_init_(module: nn.Module) -> None:
    """torchvision's ResNet init (what `pretrained = false` gives): kaiming-normal fan_out convs, BN 1/0."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def film(h: torch.Tensor, proj: nn.Linear, lang: torch.Tensor) -> torch.Tensor:
    """FiLM: beta is the first C outputs, gamma the next C; h <- (1 + gamma) h + beta."""
    c = h.shape[1]
    beta, gamma = proj(lang).reshape(-1, 2 * c, 1, 1).split([c, c], dim=1)
    return (1 + gamma) * h + beta


class SpatialSoftmax(nn.Module):
    """Keypoints from a softmax over positions (no temperature).

    Coordinate convention of the code: ``meshgrid(linspace(-1,1,W), linspace(-1,1,H))`` with
    'ij' indexing, flattened, so for flat position k = row*W + col, pos_x[k] = lin(row): "x" is
    the vertical coordinate. Output [kx (num_kp) | ky (num_kp)].
    """

    def __init__(self, c: int, h: int, w: int, num_kp: int):
        super().__init__()
        self._spatial_conv = nn.Conv2d(c, num_kp, kernel_size=1)
        pos_x, pos_y = torch.meshgrid(torch.linspace(-1, 1, w), torch.linspace(-1, 1, h), indexing="ij")
        self.register_buffer("pos_x", pos_x.reshape(1, w * h))
        self.register_buffer("pos_y", pos_y.reshape(1, w * h))
        self.num_kp, self.c, self.h, self.w = num_kp, c, h, w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.num_kp != self.c:
            x = self._spatial_conv(x)
        attention = F.softmax(x.reshape(-1, self.h * self.w), dim=-1)
        kx = (self.pos_x * attention).sum(1).reshape(-1, self.num_kp)
        ky = (self.pos_y * attention).sum(1).reshape(-1, self.num_kp)
        return torch.cat([kx, ky], dim=1)


class SpatialProjection(nn.Module):
    def __init__(self, c: int, h: int, w: int, out_dim: int):
        super().__init__()
        self.spatial_softmax = SpatialSoftmax(c, h, w, num_kp=out_dim // 2)
        self.projection = nn.Linear(out_dim // 2 * 2, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.projection(self.spatial_softmax(x))


class ResnetEncoder(nn.Module):
    """One camera: ResNet-18 trunk to layer2 with FiLM after every block, spatial projection to `out_dim`."""

    def __init__(self, image_size: int, width: int, text_dim: int, out_dim: int):
        super().__init__()
        w1, w2 = width, 2 * width
        self.resnet18_base = nn.Sequential(
            nn.Conv2d(3, w1, 7, 2, 3, bias=False), nn.BatchNorm2d(w1), nn.ReLU(inplace=False),
            nn.MaxPool2d(3, 2, 1))
        self.block_1 = BasicBlock(w1, w1)
        self.block_2 = BasicBlock(w1, w1)
        self.block_3 = BasicBlock(w1, w2, stride=2)
        self.block_4 = BasicBlock(w2, w2)
        resnet_init_(self)
        self.lang_proj1 = nn.Linear(text_dim, 2 * w1)
        self.lang_proj2 = nn.Linear(text_dim, 2 * w1)
        self.lang_proj3 = nn.Linear(text_dim, 2 * w2)
        self.lang_proj4 = nn.Linear(text_dim, 2 * w2)
        side = image_size // 8
        self.projection_layer = SpatialProjection(w2, side, side, out_dim)

    def forward(self, x: torch.Tensor, lang: torch.Tensor) -> torch.Tensor:
        h = self.resnet18_base(x)
        h = film(self.block_1(h), self.lang_proj1, lang)
        h = film(self.block_2(h), self.lang_proj2, lang)
        h = film(self.block_3(h), self.lang_proj3, lang)
        h = film(self.block_4(h), self.lang_proj4, lang)
        return self.projection_layer(h)


class LanguageEncoder(nn.Module):
    """The code's MLPEncoder with num_layers = 1: one Linear of the frozen text embedding."""

    def __init__(self, text_dim: int, out_dim: int):
        super().__init__()
        self.projection = nn.Sequential(nn.Linear(text_dim, out_dim))

    def forward(self, task_emb: torch.Tensor) -> torch.Tensor:
        return self.projection(task_emb)


class ExtraModalityTokens(nn.Module):
    """One Linear per proprio modality, stacked as tokens [joint, gripper] (B, T, 2, E).

    The code keeps a stray `proprio_mlp` attribute pointing at the last encoder; it shows up
    in its state dict (``extra_encoder.proprio_mlp.0.*``), so it is kept here too.
    """

    def __init__(self, out_dim: int):
        super().__init__()
        self.encoders = nn.ModuleList([nn.Sequential(nn.Linear(d, out_dim)) for _, d in PROPRIO])
        self.proprio_mlp = self.encoders[-1]

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.stack([enc(obs[name]) for enc, (name, _) in zip(self.encoders, PROPRIO)], dim=-2)


def add_perception(policy: nn.Module, cfg: ResolvedConfig, out_dim: int) -> None:
    """Give `policy` its perception modules under the authors' policy-level names."""
    s = cfg.size
    policy.encoders = nn.ModuleList([ResnetEncoder(s.image_size, s.resnet_width, s.text_dim, out_dim) for _ in CAMERAS])
    policy.language_encoder = LanguageEncoder(s.text_dim, out_dim)
    policy.extra_encoder = ExtraModalityTokens(out_dim)


def spatial_encode(p: nn.Module, obs: dict[str, torch.Tensor], task_emb: torch.Tensor) -> torch.Tensor:
    """Tokens (B, T, 5, E) in the order [lang, joint, gripper, agentview, eye_in_hand].

    `p` holds ``encoders``, ``language_encoder`` and ``extra_encoder`` (a policy, so the names
    are the policy's state-dict keys). FiLM reads the raw text embedding, repeated over T.
    """
    extra = p.extra_encoder(obs)
    B, T = extra.shape[:2]
    lang = p.language_encoder(task_emb).reshape(B, 1, 1, -1).expand(-1, T, -1, -1)
    tokens = [lang, extra]
    film_lang = task_emb.reshape(B, 1, -1).expand(-1, T, -1).reshape(B * T, -1)
    for enc, cam in zip(p.encoders, CAMERAS):
        x = obs[cam]
        tokens.append(enc(x.reshape(B * T, *x.shape[2:]), film_lang).reshape(B, T, 1, -1))
    return torch.cat(tokens, dim=-2)
