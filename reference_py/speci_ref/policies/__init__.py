"""One file per policy: SPECI and the baselines ResNet-T, ResNet-RNN, ViT-T."""
from __future__ import annotations

from ..config import ResolvedConfig


def build_policy(cfg: ResolvedConfig, seed: int = 0):
    """The policy `cfg.policy`, initialised deterministically from `seed`."""
    from .resnet_rnn import ResnetRnnPolicy
    from .resnet_t import ResnetTPolicy
    from .speci import SpeciPolicy
    from .vit_t import VitTPolicy
    cls = {"speci": SpeciPolicy, "resnet_t": ResnetTPolicy, "resnet_rnn": ResnetRnnPolicy, "vit_t": VitTPolicy}
    return cls[cfg.policy](cfg, seed)
