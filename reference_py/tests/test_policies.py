"""Shapes of every policy, variant and ablation; state-dict names equal the authors' keys."""
import dataclasses
import itertools
import json
from pathlib import Path

import pytest
import torch

from speci_ref.config import resolve
from speci_ref.policies import build_policy
from speci_ref.policies.speci import SpeciPolicy

from conftest import make_batch

AUTHORS_KEYS = Path(__file__).parent / "data" / "authors_speci_state_dict.json"


@pytest.mark.parametrize("policy", ["speci", "resnet_t", "resnet_rnn", "vit_t"])
@pytest.mark.parametrize("variant", ["paper", "official"])
def test_forward_loss_and_act_shapes(policy, variant):
    cfg = resolve(policy, "tiny", variant)
    model = build_policy(cfg, seed=3)
    batch = make_batch(cfg)
    (means, stds, logits), aux = model.head_params(batch, train=True)
    T, K = cfg.size.seq_len, cfg.size.gmm_modes
    assert means.shape == (2, T, K, 7) and stds.shape == (2, T, K, 7) and logits.shape == (2, T, K)
    total, nll, aux = model.loss(batch)
    assert torch.isfinite(total) and aux.shape == ()
    total.backward()
    model.eval()
    model.reset()
    for _ in range(cfg.size.seq_len + 2):   # past the queue length
        a = model.act({k: v[:, 0] for k, v in batch["obs"].items()}, batch["task_emb"])
        assert a.shape == (2, 7) and torch.isfinite(a).all()


@pytest.mark.parametrize("hier,codebook,mode_approx", list(itertools.product([True, False], repeat=3)))
def test_every_ablation_builds_and_runs(hier, codebook, mode_approx):
    cfg = resolve("speci", "tiny", "official").with_ablation(hier=hier, codebook=codebook, mode_approx=mode_approx)
    model = SpeciPolicy(cfg, 0)
    keys = model.state_dict().keys()
    assert any(k.startswith("prompt.") for k in keys) == codebook
    assert ("CP_U.weight" in keys) == mode_approx
    assert any(k.startswith("temporal_transformer_action.") for k in keys) == hier
    total, _, _ = model.loss(make_batch(cfg))
    total.backward()
    assert torch.isfinite(total)


def test_same_seed_same_model_bit_identical():
    cfg = resolve("speci", "tiny", "paper")
    a, b = SpeciPolicy(cfg, 7).state_dict(), SpeciPolicy(cfg, 7).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    c = SpeciPolicy(cfg, 8).state_dict()
    assert not torch.equal(a["CP_U.weight"], c["CP_U.weight"])


def test_official_state_dict_matches_the_authors_keys_and_shapes():
    """Keys and shapes dumped from the authors' BCHierarchicalTransformerCPPromptPolicy (commit 3b5bdea,
    paper size, CLIP width 512) by `python -m speci_ref.authors_check`'s harness."""
    cfg = resolve("speci", "paper", "official")
    cfg = dataclasses.replace(cfg, size=dataclasses.replace(cfg.size, text_dim=512))
    ours = {k: list(v.shape) for k, v in SpeciPolicy(cfg, 0).state_dict().items()}
    theirs = json.loads(AUTHORS_KEYS.read_text())
    assert sorted(set(theirs) - set(ours)) == [] and sorted(set(ours) - set(theirs)) == []
    assert {k: v for k, v in ours.items() if theirs[k] != v} == {}
    assert len(ours) == 336


def test_paper_variant_uses_the_same_names_plus_cp_factors():
    cfg = resolve("speci", "tiny", "paper")
    keys = set(SpeciPolicy(cfg, 0).state_dict())
    official = set(SpeciPolicy(resolve("speci", "tiny", "official"), 0).state_dict())
    assert "CP_lambda" in keys and "CP_C" not in keys
    # paper: no MA on the MLP (plain `net.*` keys); everything else keeps the authors' names
    renamed = {k for k in official - keys if "mlp_CP" in k or ".fc1." in k or ".fc2." in k}
    assert official - keys - {"CP_C"} == renamed
