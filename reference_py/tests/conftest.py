import pytest
import torch

from speci_ref.config import resolve


def make_batch(cfg, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = cfg.size
    T, S = s.seq_len, s.image_size
    return {"obs": {"agentview_rgb": torch.rand(B, T, 3, S, S, generator=g),
                    "eye_in_hand_rgb": torch.rand(B, T, 3, S, S, generator=g),
                    "joint_states": torch.randn(B, T, 7, generator=g),
                    "gripper_states": torch.randn(B, T, 2, generator=g)},
            "task_emb": torch.randn(B, s.text_dim, generator=g),
            "actions": torch.rand(B, T, 7, generator=g) * 2 - 1}


@pytest.fixture(params=["paper", "official"])
def tiny_cfg(request):
    return resolve("speci", "tiny", request.param)
