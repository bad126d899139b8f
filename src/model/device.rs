//! Where the model runs, by name: `flex` (burn's Flex CPU backend, the default) or `cuda` /
//! `cuda:N` (burn's CUDA backend, cargo feature `cuda`; architecture.md, "Framework").
//!
//! The model code is the same on both: burn 0.22 picks the backend from the `Device` at run
//! time. Our fast CPU kernels (convolution, pooling, BatchNorm, linear layers) apply on Flex only;
//! on CUDA every layer runs on burn's own ops (kernels JIT-compiled by NVRTC: no CUDA toolkit at
//! build time, the NVIDIA driver and NVRTC at run time).

use burn::tensor::Device;
use std::sync::atomic::{AtomicBool, Ordering};

/// Device names `parse` accepts, for help texts and errors.
pub const DEVICE_NAMES: &str = "flex, cuda, cuda:N";

/// The device called `name` (see [`DEVICE_NAMES`]); an error names what was expected, and says
/// when the binary lacks the `cuda` feature.
pub fn parse(name: &str) -> Result<Device, String> {
    match name {
        "flex" | "cpu" => Ok(Device::flex()),
        _ => match name.strip_prefix("cuda") {
            Some(rest) => cuda(
                index(rest)
                    .ok_or_else(|| format!("device `{name}`: expected `cuda` or `cuda:N` with N a GPU index"))?,
            ),
            None => Err(format!("unknown device `{name}`: expected one of {DEVICE_NAMES}")),
        },
    }
}

/// `""` -> 0, `":N"` -> N.
fn index(rest: &str) -> Option<usize> {
    match rest {
        "" => Some(0),
        _ => rest.strip_prefix(':')?.parse().ok(),
    }
}

#[cfg(feature = "cuda")]
fn cuda(index: usize) -> Result<Device, String> {
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda(_: usize) -> Result<Device, String> {
    Err("this binary was built without the `cuda` feature: rebuild with `--features cuda` (bash scripts/gpu_check.sh does)".into())
}

/// Whether `device` is the Flex CPU device (with or without autodiff).
pub fn is_flex(device: &Device) -> bool {
    device.clone().without_autodiff() == Device::flex()
}

/// Process-wide (see [`set_burn_ops_only`]).
static BURN_OPS_ONLY: AtomicBool = AtomicBool::new(false);

/// Which implementation the layers use on Flex: ours (the default) or, with `on`, burn's own ops
/// in every layer. That is the code path the CUDA backend takes, so the golden suite can check it
/// on a CPU (`speci parity --golden --kernels burn`, tests/golden_burn_ops.rs).
pub fn set_burn_ops_only(on: bool) {
    BURN_OPS_ONLY.store(on, Ordering::SeqCst);
}

/// Whether [`set_burn_ops_only`] is on.
pub fn burn_ops_only() -> bool {
    BURN_OPS_ONLY.load(Ordering::SeqCst)
}

/// Whether our fast kernels (src/model/layers' `Fast*` extensions on speci-kernels) run on
/// `device`: on Flex, unless [`set_burn_ops_only`] turned them off.
pub fn our_kernels_apply(device: &Device) -> bool {
    is_flex(device) && !burn_ops_only()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_bad_ones_say_what_was_expected() {
        assert!(is_flex(&parse("flex").unwrap()));
        assert!(is_flex(&parse("cpu").unwrap().autodiff()));
        let unknown = parse("tpu").unwrap_err();
        assert!(unknown.contains("`tpu`") && unknown.contains(DEVICE_NAMES), "{unknown}");
        let bad_index = parse("cuda:x").unwrap_err();
        assert!(bad_index.contains("cuda:N"), "{bad_index}");
        #[cfg(not(feature = "cuda"))]
        assert!(parse("cuda:1").unwrap_err().contains("--features cuda"));
    }
}
