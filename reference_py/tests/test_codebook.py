"""Skill codebook: Gram-Schmidt, expansion, freezing, top-C, and the official [verified] facts."""
import dataclasses

import pytest
import torch

from speci_ref.codebook import SkillCodebook, gram_schmidt, ortho_penalty, select_top_c, slot_window
from speci_ref.config import resolve
from speci_ref.policies.speci import SpeciPolicy

from conftest import make_batch


def normal_draws(seed):
    g = torch.Generator().manual_seed(seed)
    return lambda d: torch.randn(d, generator=g)


@pytest.mark.parametrize("start,end", [(0, 5), (3, 7), (10, 12)])
def test_new_rows_orthonormal_to_all_earlier_rows(start, end):
    rows = gram_schmidt(torch.zeros(12, 16), 0, start, normal_draws(0)) if start else torch.zeros(12, 16)
    out = gram_schmidt(rows, start, end, normal_draws(1))
    assert torch.equal(out[:start], rows[:start])
    assert torch.count_nonzero(out[end:]) == 0
    gram = out[:end] @ out[:end].T
    torch.testing.assert_close(gram, torch.eye(end), atol=1e-5, rtol=0)


def test_degenerate_draw_is_redrawn():
    basis = torch.eye(4)[:3]
    rows = torch.cat([basis, torch.zeros(1, 4)])
    draws = iter([torch.tensor([1.0, 2.0, 3.0, 0.0]), torch.tensor([0.5, 0.0, 0.0, 2.0])])   # first lies in the span
    out = gram_schmidt(rows, 3, 4, lambda d: next(draws))
    torch.testing.assert_close(out[3], torch.tensor([0.0, 0.0, 0.0, 1.0]))


def test_gram_schmidt_matches_qr():
    g = torch.Generator().manual_seed(5)
    draws = [torch.randn(8, generator=g, dtype=torch.float64) for _ in range(5)]
    it = iter(draws)
    out = gram_schmidt(torch.zeros(5, 8, dtype=torch.float64), 0, 5, lambda d: next(it))
    q, r = torch.linalg.qr(torch.stack(draws).T)
    q = q * torch.sign(torch.diagonal(r))        # QR up to signs
    torch.testing.assert_close(out, q.T, atol=1e-10, rtol=0)


def test_slot_windows():
    assert slot_window("actual", 0, 10, train=True) == dataclasses.replace(slot_window("actual", 0, 10, True), end=10, frozen=0)
    assert (slot_window("actual", 3, 10, True).end, slot_window("actual", 3, 10, True).frozen) == (40, 30)
    assert (slot_window("actual", 3, 10, False).end, slot_window("actual", 3, 10, False).frozen) == (40, 0)
    for task in (0, 1, 5):   # the code's hard-coded task_count = 1
        w = slot_window("hardcoded", task, 10, True)
        assert (w.end, w.frozen) == (20, 10)


def test_top_c_weights():
    g = torch.Generator().manual_seed(0)
    q, k, a = torch.randn(3, 6, 8, generator=g), torch.randn(9, 8, generator=g), torch.randn(9, 8, generator=g)
    alpha = select_top_c(q, k, a, 4)
    assert (alpha >= 0).all()
    torch.testing.assert_close(alpha.sum(-1), torch.ones(3, 6))
    assert ((alpha > 0).sum(-1) <= 4).all()
    perm = torch.randperm(9, generator=g)
    torch.testing.assert_close(select_top_c(q, k[perm], a[perm], 4), alpha[..., perm])


@pytest.mark.parametrize("variant", ["paper", "official"])
def test_expansion_keeps_earlier_rows_bit_identical(variant):
    cfg = resolve("speci", "tiny", variant)
    cb = SkillCodebook(cfg, torch.Generator().manual_seed(0))
    M = cfg.size.skills_per_task
    before = {k: v.clone() for k, v in cb.state_dict().items()}
    cb.expand(1)
    cb.expand(2)
    for name, old in before.items():
        new = cb.state_dict()[name].reshape(cb.pool, -1)
        old = old.reshape(cb.pool, -1)
        assert torch.equal(new[:M], old[:M])
        torch.testing.assert_close(new[:3 * M] @ new[:3 * M].T, torch.eye(3 * M), atol=1e-5, rtol=0)
        assert torch.count_nonzero(new[3 * M:]) == 0


def _codebook_grads(cfg, task):
    model = SpeciPolicy(cfg, 0)
    for k in range(1, task + 1):
        model.start_task(k)
    total, _, _ = model.loss(make_batch(cfg))
    total.backward()
    return model, {n: p.grad for n, p in model.named_parameters() if n.startswith("prompt.")}


@pytest.mark.parametrize("task", [0, 1, 2])
def test_paper_frozen_subsets_get_zero_gradient(task):
    cfg = resolve("speci", "tiny", "paper")
    M = cfg.size.skills_per_task
    model, grads = _codebook_grads(cfg, task)
    for name, grad in grads.items():
        g = grad.reshape(grad.shape[0], -1)
        assert torch.count_nonzero(g[:task * M]) == 0, name          # frozen earlier subsets
        assert torch.count_nonzero(g[(task + 1) * M:]) == 0, name    # not yet allocated
    assert torch.count_nonzero(grads["prompt.e_p_0"][task * M:(task + 1) * M]) > 0
    assert model.prompt.trainable_rows() == (task * M, (task + 1) * M)


def test_official_task0_zero_slots_and_their_zero_gradient():
    """[verified] at task 0 slots M..2M are exactly zero and K, A there get zero gradient."""
    cfg = resolve("speci", "tiny", "official")
    M = cfg.size.skills_per_task
    model, grads = _codebook_grads(cfg, 0)
    sd = model.state_dict()
    for l in range(cfg.size.num_layers):
        for kind in ("e_k", "e_a", "e_p"):
            assert torch.count_nonzero(sd[f"prompt.{kind}_{l}"][M:]) == 0
        for kind in ("e_k", "e_a"):
            assert torch.count_nonzero(grads[f"prompt.{kind}_{l}"]) == 0   # [0,M) detached, [M,2M) zero
        assert torch.count_nonzero(grads[f"prompt.e_p_{l}"][:M]) == 0
        assert torch.count_nonzero(grads[f"prompt.e_p_{l}"][M:2 * M]) > 0   # only P's trainable rows move


def test_official_ortho_loss_is_the_constant_0_03_at_task_0():
    """[verified] mu = 0.1, 4 layers, 10 zero slots of 20: 4 * 0.1 * 3 * (10 / 400) = 0.03, with no gradient."""
    cfg = resolve("speci", "paper", "official")
    cb = SkillCodebook(cfg, torch.Generator().manual_seed(0))
    x = torch.randn(2, 50, cfg.size.embed_size)
    total = sum(cb(x, l, train=True)[1] for l in range(4))
    assert abs(total.item() - 0.03) < 1e-7
    total.backward()
    assert all(p.grad is None or torch.count_nonzero(p.grad) == 0 for p in cb.parameters())
    assert cb(x, 0, train=False)[1].item() == 0.0


def test_ortho_penalty_hand_computation():
    x = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    # X X^T - I = [[0, 1], [1, 1]] -> mean of squares = 3/4
    assert ortho_penalty(x).item() == 0.75


def test_official_multitask_prompts_are_identically_zero():
    """[verified] §4.6: process_task_count(-1) fills rows 90-99 and zeroes 0-89; forward reads 0-19."""
    cfg = resolve("speci", "paper", "official")
    cb = SkillCodebook(cfg, torch.Generator().manual_seed(0))
    cb.start_multitask()
    k = cb.e_k_0.data
    assert torch.count_nonzero(k[:90]) == 0
    torch.testing.assert_close(k[90:].norm(dim=1), torch.ones(10))
    (ek, ev), _, _ = cb(torch.randn(1, 50, cfg.size.embed_size), 0, train=True)
    assert torch.count_nonzero(ek) == 0 and torch.count_nonzero(ev) == 0


def test_paper_multitask_reads_the_whole_orthonormal_pool():
    cfg = resolve("speci", "tiny", "paper")
    cb = SkillCodebook(cfg, torch.Generator().manual_seed(0))
    cb.start_multitask()
    K, _, _ = cb.window(0, train=True)
    assert K.shape[0] == cb.pool and K.requires_grad
    torch.testing.assert_close(K @ K.T, torch.eye(cb.pool), atol=1e-5, rtol=0)


def test_official_task0_about_half_the_selections_hit_zero_slots():
    """[verified] §2.8: top-10 of 20 slots, 10 of them zero (cosine exactly 0)."""
    cfg = resolve("speci", "paper", "official")
    cb = SkillCodebook(cfg, torch.Generator().manual_seed(0))
    _, _, alpha = cb(torch.randn(4, 50, cfg.size.embed_size), 0, train=False)
    hits = (alpha[..., 10:20] > 0).sum().item() / (alpha > 0).sum().item()
    assert 0.3 < hits < 0.7


def test_gram_schmidt_refuses_more_rows_than_dimensions():
    rows = gram_schmidt(torch.zeros(6, 4), 0, 4, normal_draws(0))
    with pytest.raises(ValueError, match="row 4 cannot be orthogonal to 4 earlier rows in 4 dimensions"):
        gram_schmidt(rows, 4, 5, normal_draws(1))
