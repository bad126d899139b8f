"""Mode approximation: V = 0 is the identity, dW reconstructions, ranks, task-specific factors."""
import itertools

import pytest
import torch

from speci_ref import attention
from speci_ref.config import resolve
from speci_ref.mode_approx import ModeApprox, reconstruct_delta
from speci_ref.policies.speci import SpeciPolicy
from speci_ref.temporal import block_causal_mask

from conftest import make_batch


def _ma(form, task_specific=False, seed=0):
    cfg = resolve("speci", "tiny", "official").with_switches(ma_form=form, ma_task_specific=task_specific)
    torch.manual_seed(seed)
    return cfg, ModeApprox(cfg)


@pytest.mark.parametrize("form", ["tucker", "cp"])
def test_zero_v_gives_bit_identical_base_layer(form):
    cfg, ma = _ma(form)
    E, H, D = cfg.size.embed_size, cfg.size.num_heads, cfg.size.head_output_size
    msa = attention.SelfAttention(E, H, D, 0.0, ma).eval()
    x = torch.randn(2, 20, E)
    mask = block_causal_mask(4, 5)
    with_ma = msa(x, mask, ma)
    # the same layer computed without any CP branch
    q, k, v = msa.qkv(x).reshape(2, 20, 3, H, D).permute(2, 0, 3, 1, 4)
    logits = (q @ k.transpose(-2, -1)) * D ** -0.5
    o = logits.masked_fill(~mask, float("-inf")).softmax(-1) @ v
    base = msa.proj(o.transpose(1, 2).reshape(2, 20, E))
    assert torch.equal(with_ma, base)
    assert torch.count_nonzero(reconstruct_delta(ma, msa.CP_attention)) == 0


def test_zero_v_whole_model_equals_model_without_mode_approx_branches():
    cfg = resolve("speci", "tiny", "official")
    model = SpeciPolicy(cfg, 1).eval()
    batch = make_batch(cfg)
    out = model.head_params(batch, train=False)[0]
    model.ma.branch = lambda x, s, d: torch.zeros(*x.shape[:-1], cfg.size.embed_size)
    model.ma.CP_U.forward = lambda x: torch.zeros(*x.shape[:-1], model.ma.rank)   # also the MLP's inline branch
    again = model.head_params(batch, train=False)[0]
    assert all(torch.equal(a, b) for a, b in zip(out, again))


def test_cp_delta_is_the_sum_of_rank_one_outer_products():
    cfg, ma = _ma("cp")
    torch.nn.init.normal_(ma.CP_V.weight)
    factor = ma.new_factor(4)
    delta = reconstruct_delta(ma, factor)            # (4, E, E)
    lam, U, V = ma.CP_lambda, ma.CP_U.weight, ma.CP_V.weight
    explicit = torch.zeros_like(delta)
    for r in range(ma.rank):
        explicit += lam[r] * torch.einsum("w,i,j->wij", factor[r], U[r], V[:, r])
    torch.testing.assert_close(delta, explicit, rtol=1e-5, atol=1e-6)


def test_tucker_delta_is_the_dense_core_contraction():
    cfg, ma = _ma("tucker")
    torch.nn.init.normal_(ma.CP_V.weight)
    factor = ma.new_factor(4)
    delta = reconstruct_delta(ma, factor)
    C, U, V = ma.CP_C, ma.CP_U.weight, ma.CP_V.weight
    R = ma.rank
    explicit = torch.zeros_like(delta)
    for a, b, c in itertools.product(range(R), repeat=3):
        explicit += C[a, b, c] * torch.einsum("w,i,j->wij", factor[c], U[a], V[:, b])
    torch.testing.assert_close(delta, explicit, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("form", ["tucker", "cp"])
def test_every_mode_unfolding_has_rank_at_most_r(form):
    cfg, ma = _ma(form)
    torch.nn.init.normal_(ma.CP_V.weight)
    delta = reconstruct_delta(ma, ma.new_factor(4)).double()   # (n_w, E, E)
    R = ma.rank
    for mode in range(2):   # the E x (E n_w) unfoldings; the n_w-mode has rank <= n_w anyway
        unfolded = delta.movedim(mode + 1, 0).reshape(delta.shape[mode + 1], -1)
        assert torch.linalg.matrix_rank(unfolded, rtol=1e-4) <= R   # float32 round-off is not rank


def test_task_specific_factors_are_untouched_by_other_tasks():
    cfg = resolve("speci", "tiny", "paper")
    assert cfg.switches.ma_task_specific
    model = SpeciPolicy(cfg, 0)
    torch.nn.init.normal_(model.CP_V.weight, std=0.1)
    model.start_task(1)
    total, _, _ = model.loss(make_batch(cfg))
    total.backward()
    lam = model.CP_lambda.grad
    assert torch.count_nonzero(lam[1]) > 0 and torch.count_nonzero(lam[0]) == 0 and torch.count_nonzero(lam[2]) == 0
    factor = model.temporal_transformer_skill.layers[0][1].CP_attention.grad
    assert torch.count_nonzero(factor[1]) > 0 and torch.count_nonzero(factor[[0, 2]]) == 0
