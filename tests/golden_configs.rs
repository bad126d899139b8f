//! The Rust config resolver agrees exactly with the Python reference's (golden/configs.json,
//! written by `python -m speci_ref.golden`), for every policy x size x variant.

use speci::config::{default_configs_dir, Ablation, ResolvedConfig, POLICIES, SIZES, VARIANTS};
use std::path::PathBuf;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

#[test]
fn python_and_rust_resolve_identical_configs() {
    let path = golden_dir().join("configs.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e} (run `make golden`)", path.display()));
    let python: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    assert_eq!(
        python.len(),
        POLICIES.len() * SIZES.len() * VARIANTS.len(),
        "{}: expected every policy x size x variant",
        path.display()
    );
    for (key, want) in &python {
        let parts: Vec<&str> = key.split('/').collect();
        let cfg = ResolvedConfig::resolve(&default_configs_dir(), parts[0], parts[1], parts[2], Ablation::default())
            .unwrap_or_else(|e| panic!("{key}: {e}"));
        let got = serde_json::to_value(&cfg).unwrap();
        assert_eq!(&got, want, "{key}: Rust and Python resolve different configs");
    }
}

#[test]
fn golden_manifest_lists_existing_files() {
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(golden_dir().join("manifest.json")).unwrap()).unwrap();
    let cases = manifest["cases"].as_object().expect("manifest.cases");
    assert!(cases.len() >= 30);
    for (name, case) in cases {
        let file = golden_dir().join(case["file"].as_str().unwrap());
        let bytes = std::fs::read(&file).unwrap_or_else(|e| panic!("{name}: {}: {e}", file.display()));
        // safetensors: 8-byte little-endian header length, then a JSON header naming every tensor.
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        for group in case["tensors"].as_object().unwrap().values() {
            for tensor in group.as_array().unwrap() {
                assert!(
                    header.get(tensor.as_str().unwrap()).is_some(),
                    "{name}: {tensor} missing from {}",
                    file.display()
                );
            }
        }
    }
}
