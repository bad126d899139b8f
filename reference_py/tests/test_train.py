"""Optimizer membership, exact freezing under AdamW, and a loss that goes down."""
import torch

from speci_ref.config import resolve
from speci_ref.policies.speci import SpeciPolicy
from speci_ref.train import cosine_lr, make_optimizer, optimizer_parameters, train_step

from conftest import make_batch


def test_official_prompts_are_not_in_the_optimizer_and_never_move():
    cfg = resolve("speci", "tiny", "official")
    model = SpeciPolicy(cfg, 0)
    prompt_ids = {id(p) for p in model.prompt.parameters()}
    assert not prompt_ids & {id(p) for p in optimizer_parameters(model)}
    before = {k: v.clone() for k, v in model.prompt.state_dict().items()}
    opt = make_optimizer(model)
    batch = make_batch(cfg)
    for _ in range(3):
        train_step(model, opt, batch)
    assert all(torch.equal(before[k], v) for k, v in model.prompt.state_dict().items())
    # their gradients pile up (the code's zero_grad never sees them)
    assert model.prompt.e_p_0.grad is not None and torch.count_nonzero(model.prompt.e_p_0.grad) > 0


def test_paper_frozen_rows_stay_bit_identical_with_weight_decay():
    cfg = resolve("speci", "tiny", "paper")
    model = SpeciPolicy(cfg, 0)
    model.start_task(1)
    M = cfg.size.skills_per_task
    before = {k: v.clone() for k, v in model.prompt.state_dict().items()}
    opt = make_optimizer(model, lr=1e-2)
    batch = make_batch(cfg)
    losses = [train_step(model, opt, batch)[0] for _ in range(5)]
    for k, v in model.prompt.state_dict().items():
        assert torch.equal(v[:M], before[k][:M]), k              # task 0's subset, frozen exactly
        assert not torch.equal(v[M:2 * M], before[k][M:2 * M]), k   # task 1's subset trains
    assert losses[-1] < losses[0]


def test_cosine_schedule_endpoints():
    assert cosine_lr(0) == 1e-4 and abs(cosine_lr(50) - 1e-5) < 1e-18


def test_other_tasks_mode_factors_stay_bit_identical_with_weight_decay():
    cfg = resolve("speci", "tiny", "paper")
    model = SpeciPolicy(cfg, 0)
    torch.nn.init.normal_(model.CP_V.weight, std=0.1)
    model.start_task(1)
    factor = model.temporal_transformer_skill.layers[0][1].CP_attention
    before_lambda, before_factor = model.CP_lambda.detach().clone(), factor.detach().clone()
    opt = make_optimizer(model, lr=1e-2)
    batch = make_batch(cfg)
    for _ in range(3):
        train_step(model, opt, batch)
    for now, before in ((model.CP_lambda, before_lambda), (factor, before_factor)):
        assert torch.equal(now[0], before[0]) and torch.equal(now[2], before[2])   # tasks 0 and 2 untouched
        assert not torch.equal(now[1], before[1])                                   # task 1 trains
