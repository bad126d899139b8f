"""Shapes of every module, in both variants."""
import torch

from speci_ref import attention
from speci_ref.codebook import SkillCodebook
from speci_ref.decoders import ActionDecoder, SkillDecoder
from speci_ref.gmm import GMMHead
from speci_ref.mode_approx import ModeApprox, reconstruct_delta
from speci_ref.perception import ExtraModalityTokens, LanguageEncoder, ResnetEncoder
from speci_ref.temporal import block_causal_mask


def test_module_shapes(tiny_cfg):
    s = tiny_cfg.size
    E, H, D, T, M = s.embed_size, s.num_heads, s.head_output_size, s.seq_len, 5
    N = T * M
    ma = ModeApprox(tiny_cfg)
    x = torch.randn(2, N, E)
    enc = ResnetEncoder(s.image_size, s.resnet_width, s.text_dim, E)
    assert enc(torch.rand(3, 3, s.image_size, s.image_size), torch.randn(3, s.text_dim)).shape == (3, E)
    assert LanguageEncoder(s.text_dim, E)(torch.randn(2, s.text_dim)).shape == (2, E)
    tokens = ExtraModalityTokens(E)({"joint_states": torch.randn(2, T, 7), "gripper_states": torch.randn(2, T, 2)})
    assert tokens.shape == (2, T, 2, E)
    assert attention.SelfAttention(E, H, D, 0.1, ma)(x, block_causal_mask(T, M), ma).shape == x.shape
    prefix = (torch.randn(2, N, 1, E), torch.randn(2, N, 1, E))
    mca = attention.PromptAttention(E, H, D, 0.1, ma)
    assert mca(x, None, ma, prefix).shape == x.shape
    assert mca.last_attention.shape == (2, H, N, 2 * N)
    assert reconstruct_delta(ma, mca.CP_attention).shape == (4, E, E)
    cb = SkillCodebook(tiny_cfg)
    (ek, ev), loss, alpha = cb(x, 0, train=True)
    window = 2 * s.skills_per_task if tiny_cfg.variant == "official" else s.skills_per_task
    assert ek.shape == ev.shape == (2, N, 1, E) and alpha.shape == (2, N, window) and loss.shape == ()
    out, loss, alphas = SkillDecoder(tiny_cfg, ma, with_prompts=True)(x, M, ma, cb, train=True)
    assert out.shape == x.shape and len(alphas) == s.num_layers
    assert ActionDecoder(tiny_cfg, ma)(x, block_causal_mask(T, M), ma).shape == x.shape
    means, stds, logits = GMMHead(E, 7, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)(torch.randn(2, T, E))
    assert means.shape == stds.shape == (2, T, s.gmm_modes, 7) and logits.shape == (2, T, s.gmm_modes)
    assert (stds >= s.gmm_min_std).all() and (means.abs() <= 1).all()
