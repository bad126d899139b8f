"""speci_ref.live: the cases Rust builds through pyo3 (tests/parity_live.rs) are well-formed."""
import pytest
import torch

from speci_ref import live
from speci_ref.config import ConfigError

SMALL = {
    "temporal": {}, "resnet_encoder": {"batch": 1}, "ff_plain": {"batch": 1}, "gmm_head": {"batch": 1},
    "spatial_softmax": {"batch": 1, "channels": 3, "height": 2, "width": 3, "num_kp": 2},
    "self_attention": {"batch": 1, "form": "cp"}, "prompt_attention": {"batch": 1, "form": "none", "mask": "aligned"},
    "ff_mode_approx": {"batch": 1, "form": "tucker"}, "delta_w": {"form": "cp"},
    "gram_schmidt": {"rows": 5, "cols": 4, "start": 1, "end": 3},
    "select_top_c": {"batch": 1, "tokens": 2, "slots": 4, "dim": 3, "top_c": 2, "ties": True},
    "ortho_penalty": {"rows": 3, "dim": 4}, "model": {"batch": 1, "tasks": 1},
}


@pytest.mark.parametrize("kind", sorted(SMALL))
def test_every_kind_builds_golden_format(kind):
    tensors, meta = live.case({"kind": kind, "seed": 5, **SMALL[kind]}, {})
    assert meta["args"]["kind"] == kind
    assert any(k.startswith("output.") for k in tensors)
    prefixes = {k.split(".")[0] for k in tensors}
    assert prefixes <= {"input", "param", "output", "grad"}
    for key, t in tensors.items():
        assert t.is_contiguous() and not t.requires_grad, key


def test_same_args_same_bits():
    args = {"kind": "model", "seed": 9, "batch": 1, "variant": "paper"}
    a, _ = live.case(args, {})
    b, _ = live.case(args, {})
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_given_weights_are_loaded_strictly():
    args = {"kind": "model", "seed": 9, "batch": 1, "policy": "resnet_t", "variant": "paper"}
    base, _ = live.case(args, {})
    params = {k: v + 1.0 if v.is_floating_point() else v for k, v in base.items() if k.startswith("param.")}
    moved, _ = live.case(args, params)
    assert all(torch.equal(moved[k], params[k]) for k in params)
    with pytest.raises(RuntimeError):
        live.case(args, {"param.not_a_weight": torch.zeros(1)})


def test_bad_args_name_the_field():
    with pytest.raises(ValueError, match="field `kind`"):
        live.case({"kind": "nope", "seed": 0}, {})
    with pytest.raises(ConfigError, match="head_output_size"):
        live.case({"kind": "ff_plain", "seed": 0, "batch": 1, "size": {"embed_size": 24}}, {})


def test_switch_and_ablation_overrides_reach_the_case():
    args = {"kind": "model", "seed": 4, "batch": 1, "variant": "paper", "tasks": 1,
            "switches": {"prefix": "pooled", "prompt_query": "state_embedding"}, "ablation": {"hier": False}}
    tensors, meta = live.case(args, {})
    assert meta["config"]["switches"]["prefix"] == "pooled"
    assert meta["config"]["switches"]["prompt_query"] == "state_embedding"
    assert meta["config"]["ablation"] == {"hier": False, "codebook": True, "mode_approx": True}
    assert "output.hook.temporal_transformer" in tensors and not any("temporal_transformer_action" in k for k in tensors)
    # At one decoder layer the state embedding is the residual stream; at two the switch matters.
    two = {**args, "size": {"num_layers": 2}, "ablation": {}}
    residual, _ = live.case({**two, "switches": {}}, {})
    state, _ = live.case({**two, "switches": {"prompt_query": "state_embedding"}}, {})
    assert not torch.equal(residual["output.loss"], state["output.loss"])
    with pytest.raises(ValueError, match="field `switches`"):
        live.case({**args, "switches": {"no_such_switch": 1}}, {})
    with pytest.raises(ValueError, match="field `ablation`: unknown hierarchy"):
        live.case({**args, "ablation": {"hierarchy": False}}, {})
    with pytest.raises(ValueError, match="field `ablation`: expected true / false"):
        live.case({**args, "ablation": {"hier": "no"}}, {})
    with pytest.raises(ConfigError, match="switches.prefix"):
        live.case({**args, "switches": {"prefix": "sideways"}}, {})


def test_the_relu_margin_sees_max_pool_near_ties_but_not_exact_ones():
    from speci_ref.golden import relu_margin
    pool = torch.nn.MaxPool2d(3, 2, 1)
    x = torch.zeros(1, 1, 4, 4)
    assert relu_margin(pool, lambda m: m(x)) == float("inf"), "exact ties (ReLU's zeros) are broken alike"
    x[0, 0, 1, 1], x[0, 0, 1, 2] = 0.5, 0.5 + 3e-7
    assert relu_margin(pool, lambda m: m(x)) < 1e-6
    x[0, 0, 1, 2] = 0.75
    assert abs(relu_margin(pool, lambda m: m(x)) - 0.25) < 1e-6
    # A ReLU input near 0 is a kink too.
    relu = torch.nn.Sequential(torch.nn.ReLU())
    assert relu_margin(relu, lambda m: m(torch.tensor([1.0, -2e-7, 3.0]))) < 1e-6


@pytest.mark.parametrize("variant", ["paper", "official"])
def test_the_kink_probe_leaves_a_training_policy_as_it_was(variant):
    from speci_ref.config import resolve
    from speci_ref.golden import _batch_inputs, expanded_policy, make_batch, relu_margin
    cfg = resolve("speci", "tiny", variant)
    batch = _batch_inputs(make_batch(cfg, 2, torch.Generator().manual_seed(3)))

    def run(probe: bool):
        torch.manual_seed(0)
        policy = expanded_policy(cfg, 4, 1).train()
        if probe:
            assert relu_margin(policy, lambda m: m.loss(batch, train=True)) >= 0.0
        loss = policy.loss(batch, train=True)[0]
        return loss.item(), {k: v.clone() for k, v in policy.state_dict().items()}

    (plain, plain_state), (probed, probed_state) = run(False), run(True)
    assert plain == probed, "the probe changed the next forward (RNG or BatchNorm statistics)"
    assert plain_state.keys() == probed_state.keys() and all(torch.equal(plain_state[k], probed_state[k]) for k in plain_state)


def test_the_train_case_has_its_float64_trajectory():
    """`exact.*` mirrors the f32 outputs, comes from a float64 run of the same steps (close to,
    not equal to, the f32 values), and leaves torch's default dtype as it was."""
    tensors, _ = live.case({"kind": "train", "seed": 5, "batch": 1, "variant": "paper"}, {})
    outputs = {k[len("output."):] for k in tensors if k.startswith("output.")}
    exact = {k[len("exact."):] for k in tensors if k.startswith("exact.")}
    assert exact == outputs and {"losses", "grad_norms"} <= exact
    assert torch.get_default_dtype() == torch.float32
    for k in exact:
        f32, f64 = tensors[f"output.{k}"], tensors[f"exact.{k}"]
        assert f64.dtype == torch.float32 and f64.shape == f32.shape, k
        assert torch.allclose(f32, f64, rtol=1e-3, atol=1e-3), k
    assert not torch.equal(tensors["output.losses"], tensors["exact.losses"]), "the exact run must not be the f32 one"


def test_the_train_case_runs_the_control_only_when_asked():
    """`control` adds PyTorch's f32 training without oneDNN (`control.*`) for every f32 output."""
    args = {"kind": "train", "seed": 5, "batch": 1, "variant": "official"}
    plain, _ = live.case(args, {})
    assert not any(k.startswith("control.") for k in plain)
    tensors, _ = live.case({**args, "control": True}, {})
    outputs = {k[len("output."):] for k in tensors if k.startswith("output.")}
    assert {k[len("control."):] for k in tensors if k.startswith("control.")} == outputs
    assert all(torch.equal(tensors[k], plain[k]) for k in plain), "the control leaves the case's other tensors alone"
    assert torch.backends.mkldnn.enabled, "oneDNN is back on afterwards"
