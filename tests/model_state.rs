//! State-dict loading and seeded initialisation of the model's modules.

use burn::tensor::Device;
use speci::model::layers::{AttentionDims, SelfAttention};
use speci::model::state::{with_seed, HostTensor, StateDict, VarBuilder};

fn dims() -> AttentionDims {
    AttentionDims { dim: 8, heads: 2, head_size: 4, dropout: 0.0 }
}

fn fresh_state(seed: u64) -> StateDict {
    let device = Device::flex();
    with_seed(&device, seed, || {
        let vb = VarBuilder::init(seed, &device);
        let _attn = SelfAttention::new(&vb, dims(), None);
        vb.finish().expect("a fresh build has no load problems").state_dict()
    })
}

#[test]
fn load_reports_every_missing_extra_and_misshaped_tensor() {
    let mut state = fresh_state(1);
    state.tensors.remove("qkv.weight");
    state.tensors.insert("output_layer.0.bias".into(), HostTensor::f32(vec![3], vec![0.0; 3]));
    state.tensors.insert("stray.weight".into(), HostTensor::f32(vec![1], vec![0.0]));
    let vb = VarBuilder::load(state, &Device::flex());
    let _attn = SelfAttention::new(&vb, dims(), None);
    let err = vb.finish().expect_err("the state dict is broken three ways");
    assert_eq!(err.missing, vec![("qkv.weight".to_owned(), vec![24, 8])]);
    assert_eq!(err.extra, vec![("stray.weight".to_owned(), vec![1])]);
    assert_eq!(err.mismatched, vec![("output_layer.0.bias".to_owned(), vec![8], vec![3])]);
    let text = err.to_string();
    for needle in [
        "missing    qkv.weight: expected shape [24, 8]",
        "extra      stray.weight: found shape [1]",
        "mis-shaped output_layer.0.bias: expected shape [8], found [3]",
    ] {
        assert!(text.contains(needle), "error text lacks `{needle}`:\n{text}");
    }
}

#[test]
fn state_dict_round_trips_through_safetensors() {
    let state = fresh_state(7);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("attn.safetensors");
    state.save(&path).unwrap();
    let back = StateDict::load(&path).unwrap();
    assert_eq!(back, state);
    // ... and a module loaded from it has exactly those tensors.
    let vb = VarBuilder::load(back, &Device::flex());
    let _attn = SelfAttention::new(&vb, dims(), None);
    assert_eq!(vb.finish().unwrap().state_dict(), state);
}

#[test]
fn seeded_init_is_deterministic() {
    assert_eq!(fresh_state(42), fresh_state(42), "same seed, same parameters (bit for bit)");
    assert_ne!(fresh_state(42), fresh_state(43), "another seed, other parameters");
}

#[test]
fn missing_file_error_names_the_path() {
    let err = StateDict::load(std::path::Path::new("/nonexistent/x.safetensors")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/x.safetensors"), "{err}");
}
