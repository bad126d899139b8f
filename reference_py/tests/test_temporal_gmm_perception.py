"""PE, masks, GMM head and loss, spatial softmax convention, FiLM, token order."""
import math

import torch
import torch.distributions as D

from speci_ref import gmm
from speci_ref.config import resolve
from speci_ref.perception import SpatialSoftmax, film
from speci_ref.policies.speci import SpeciPolicy
from speci_ref.temporal import SinusoidalPositionEncoding, block_causal_mask, prompt_mask

from conftest import make_batch


def test_position_encoding_base_10_concatenated():
    pe = SinusoidalPositionEncoding(8)(3)
    t, i = 2, 1
    f = 1 / 10 ** (2 * i / 8)
    assert math.isclose(pe[t, i].item(), math.sin(t * f), rel_tol=1e-6)
    assert math.isclose(pe[t, 4 + i].item(), math.cos(t * f), rel_tol=1e-6)


def test_block_causal_mask():
    m = block_causal_mask(3, 2)
    assert m[0].tolist() == [True, True, False, False, False, False]
    assert m[3].tolist() == [True, True, True, True, False, False]


def test_misaligned_prompt_mask_matches_the_spec_table():
    """§2.7: (T=10, M=5) keys [50 prefixes | 50 tokens]; column j treated as time floor(j/10)."""
    m = prompt_mask(10, 5, 50, "misaligned")
    assert m.shape == (50, 100)
    for t, (prefixes, reals) in {0: (10, 0), 1: (20, 0), 2: (30, 0), 3: (40, 0), 4: (50, 0), 5: (50, 10), 9: (50, 50)}.items():
        row = m[5 * t]
        assert (row[:50].sum().item(), row[50:].sum().item()) == (prefixes, reals)
        assert row[:prefixes].all() and row[50:50 + reals].all()


def test_aligned_prompt_mask_never_sees_the_future():
    m = prompt_mask(4, 5, 20, "aligned")
    causal = block_causal_mask(4, 5)
    assert torch.equal(m[:, :20], causal) and torch.equal(m[:, 20:], causal)
    assert prompt_mask(4, 5, 1, "aligned")[:, 0].all()


def test_gmm_nll_equals_hand_computation_and_torch_distributions():
    g = torch.Generator().manual_seed(0)
    means = torch.tanh(torch.randn(3, 4, 2, generator=g))
    stds = torch.rand(3, 4, 2, generator=g) + 0.1
    logits = torch.randn(3, 4, generator=g)
    a = torch.randn(3, 2, generator=g)
    ours = gmm.gmm_log_prob(means, stds, logits, a)
    dist = D.MixtureSameFamily(D.Categorical(logits=logits), D.Independent(D.Normal(means, stds), 1))
    torch.testing.assert_close(ours, dist.log_prob(a), atol=1e-6, rtol=1e-6)
    b, w = 1, torch.softmax(logits[1], 0)
    hand = math.log(sum(w[k].item() * math.prod(
        math.exp(-0.5 * ((a[b, d] - means[b, k, d]) / stds[b, k, d]).item() ** 2) / (stds[b, k, d].item() * math.sqrt(2 * math.pi))
        for d in range(2)) for k in range(4)))
    assert math.isclose(ours[b].item(), hand, rel_tol=1e-5)
    assert math.isclose(gmm.gmm_nll(means, stds, logits, a).item(), -ours.mean().item(), rel_tol=1e-6)


def test_gmm_samples_converge_to_the_mixture_mean():
    means = torch.tensor([[[0.5, -0.2], [-0.4, 0.3]]])
    stds = torch.full((1, 2, 2), 0.05)
    logits = torch.tensor([[0.0, math.log(3.0)]])   # weights 1/4, 3/4
    g = torch.Generator().manual_seed(1)
    draws = torch.stack([gmm.gmm_sample(means, stds, logits, g) for _ in range(4000)])
    torch.testing.assert_close(draws.mean(0)[0], 0.25 * means[0, 0] + 0.75 * means[0, 1], atol=0.02, rtol=0)


def test_spatial_softmax_x_is_the_vertical_coordinate():
    ss = SpatialSoftmax(1, 4, 6, num_kp=1)
    x = torch.full((1, 1, 4, 6), -1e4)
    x[0, 0, 3, 1] = 0.0                       # row 3 (bottom), column 1
    kx, ky = ss(x)[0].tolist()
    # flat position k = row * W + col maps to pos_x = linspace(-1,1,W)[k // H]... as the code's 'ij' meshgrid
    pos_x, pos_y = ss.pos_x[0, 3 * 6 + 1].item(), ss.pos_y[0, 3 * 6 + 1].item()
    assert (kx, ky) == (pos_x, pos_y)
    square = SpatialSoftmax(1, 5, 5, num_kp=1)
    x = torch.full((1, 1, 5, 5), -1e4)
    x[0, 0, 4, 0] = 0.0
    assert square(x)[0].tolist() == [1.0, -1.0]   # bottom-left: x = +1 (vertical), y = -1 (horizontal)


def test_film_beta_first_then_gamma():
    proj = torch.nn.Linear(1, 4, bias=False)
    proj.weight.data = torch.tensor([[1.0], [2.0], [3.0], [4.0]])   # beta = (1, 2), gamma = (3, 4)
    h = torch.ones(1, 2, 1, 1)
    out = film(h, proj, torch.ones(1, 1))
    assert out.flatten().tolist() == [(1 + 3) * 1 + 1, (1 + 4) * 1 + 2]


def test_token_order_lang_joint_gripper_agentview_eye():
    cfg = resolve("speci", "tiny", "official")
    model = SpeciPolicy(cfg, 0)
    batch = make_batch(cfg)
    tokens = model.encode(batch["obs"], batch["task_emb"])
    assert tokens.shape == (2, cfg.size.seq_len, 5, cfg.size.embed_size)
    torch.testing.assert_close(tokens[:, 0, 0], model.language_encoder(batch["task_emb"]))
    torch.testing.assert_close(tokens[:, :, 1], model.extra_encoder.encoders[0](batch["obs"]["joint_states"]))
    torch.testing.assert_close(tokens[:, :, 2], model.extra_encoder.encoders[1](batch["obs"]["gripper_states"]))
