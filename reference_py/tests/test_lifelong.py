"""The reference's lifelong hooks (speci_ref/lifelong.py): PackNet's masks, pruning, gradient
rule and views, TSP's unmasked CP weights, ER's batch, EWC's Fisher and penalty."""
import torch
from torch import nn

from speci_ref.config import resolve
from speci_ref.golden import deterministic, make_batch
from speci_ref.lifelong import ER, EWC, PackNet, as_policy_batch, concat, run_steps, task_fisher
from speci_ref.policies import build_policy


def tiny():
    cfg = deterministic(resolve("speci", "tiny", "paper"))
    return cfg, build_policy(cfg, 3).train(), [make_batch(cfg, 2, torch.Generator().manual_seed(i)) for i in range(2)]


def test_packnet_masks_every_conv_and_linear_weight_and_tsp_skips_cp():
    cfg, policy, _ = tiny()
    layers = {n for n, m in policy.named_modules() if isinstance(m, (nn.Conv2d, nn.Linear))}
    assert set(PackNet(policy, tsp=False).masks) == {f"{n}.weight" for n in layers}
    tsp = set(PackNet(policy, tsp=True).masks)
    assert "CP_U.weight" not in tsp and tsp == {f"{n}.weight" for n in layers if "CP" not in n}


def test_pruning_keeps_the_largest_quarter_and_the_view_zeroes_later_tasks():
    cfg, policy, batches = tiny()
    hooks = PackNet(policy, tsp=False)
    hooks.start_task(policy, 0)
    w = policy.policy_head.mean_layer.weight
    w0 = w.detach().clone()
    hooks.prune(0)
    mask = hooks.masks["policy_head.mean_layer.weight"]
    n = mask.numel()
    assert int((mask == 1).sum()) == n - round(0.75 * n)
    assert float(w0[mask == 1].abs().min()) > float(w0[mask == 0].abs().max())
    assert torch.all(w[mask == 0] == 0) and torch.equal(w[mask == 1].detach(), w0[mask == 1])
    hooks.start_task(policy, 1)
    assert torch.all(mask[mask != 1] == 2)
    view = hooks.view(policy.state_dict(), 0)["policy_head.mean_layer.weight"]
    assert torch.all(view[mask == 2] == 0) and torch.equal(view[mask == 1], w[mask == 1].detach())


def test_packnet_steps_move_only_owned_weights_and_never_biases_or_norms():
    cfg, policy, batches = tiny()
    hooks = PackNet(policy, tsp=False)
    hooks.start_task(policy, 0)
    hooks.prune(0)
    hooks.start_task(policy, 1)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    run_steps(policy, hooks, batches, 2, 1e-3)
    after = policy.state_dict()
    mask = hooks.masks["policy_head.mean_layer.weight"]
    old, new = before["policy_head.mean_layer.weight"], after["policy_head.mean_layer.weight"]
    # AdamW's decoupled decay scales every entry: task 0's owned weights move by at most a factor 1 - lr * wd per step.
    assert torch.allclose(new[mask == 1], old[mask == 1], rtol=1e-6, atol=0)
    assert not torch.equal(new[mask == 2], old[mask == 2])
    assert torch.allclose(after["policy_head.mean_layer.bias"], before["policy_head.mean_layer.bias"], rtol=1e-6, atol=0)
    bn = "encoders.0.block_1.bn1"
    assert torch.equal(after[f"{bn}.running_mean"], before[f"{bn}.running_mean"])  # eval mode: no statistics


def test_er_concatenates_the_replay_batch_after_the_current_one():
    cfg, policy, batches = tiny()
    er = ER()
    er.end_task(policy, 0, batches)
    er.start_task(policy, 1)
    both = er.batch(batches[1], 0)
    assert both["actions"].shape[0] == 4
    assert torch.equal(both["actions"], concat(batches[1], batches[0])["actions"])
    assert torch.equal(both["actions"][2:], batches[0]["actions"])


def test_ewc_fisher_is_the_mean_squared_gradient_and_the_penalty_is_zero_at_the_anchor():
    cfg, policy, batches = tiny()
    fisher = task_fisher(policy, batches[:1])
    policy.zero_grad(set_to_none=True)
    for m in policy.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
    total, _, _ = policy.loss(as_policy_batch(batches[0]), train=True)
    total.backward()
    g = policy.policy_head.mean_layer.weight.grad
    assert torch.allclose(fisher["policy_head.mean_layer.weight"], g ** 2)
    ewc = EWC()
    ewc.end_task(policy.train(), 0, batches)
    assert float(ewc.penalty(policy).detach()) == 0.0
    with torch.no_grad():
        policy.policy_head.mean_layer.weight.add_(0.1)
    assert float(ewc.penalty(policy).detach()) > 0.0
