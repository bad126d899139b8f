#!/usr/bin/env bash
# The CUDA check of issue 5 (burn's CUDA backend, cargo feature `cuda`), in two halves, because
# the device machine has no Rust toolchain and no network:
#
#   here:   bash scripts/gpu_check.sh check
#           type-checks the `cuda` build (`DOCS_RS=1` skips the LLVM download below); no GPU,
#           no network needed;
#   here:   bash scripts/gpu_check.sh prepare
#           needs github.com once: cubecl-cuda's cubecl-llvm downloads a prebuilt LLVM
#           (tracel-llvm 23.1.0-4) into ~/.local/share/tracel/ at build time; a machine that
#           reaches only the package registries fails there (2026-12-18), unless that folder is
#           copied in from one that built it. Then builds `speci` with `--features cuda` only (no Python, no MuJoCo: nothing to link
#           there but the NVIDIA driver and NVRTC, loaded at run time) and puts it, stripped,
#           in .gpu/ (git-ignored) with the commit it was built from;
#   there:  bash scripts/gpu_check.sh run
#           (the device tool: run(command="bash scripts/gpu_check.sh run", carry=[".gpu"]))
#           1. every golden case on `cuda` against the stored reference tensors, with the
#              tolerances of `cargo test` (`speci parity --golden --device cuda`);
#           2. forward / train step / batch-1 inference at tiny, quick and paper sizes on `cuda`,
#              and on `flex` with every core for comparison (`speci bench model --no-torch`).
#           Reports go to $OUT (the device tool brings them back) or .gpu/out.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
llvm_sentinel="$HOME/.local/share/tracel/tracel-llvm-23.1.0-4/.tracel-llvm-installed"
case "${1:-}" in
  check)
    DOCS_RS=1 SPECI_CARGO_FEATURES=cuda bash scripts/cargo.sh check --bin speci
    ;;
  prepare)
    if [ ! -e "$llvm_sentinel" ] && ! timeout 10 bash -c 'exec 3<>/dev/tcp/github.com/443' 2>/dev/null; then
      echo "cannot build the cuda feature here: cubecl-llvm's build script downloads LLVM from github.com," >&2
      echo "which this machine cannot reach, and $llvm_sentinel is absent (see Cargo.toml, feature cuda)." >&2
      exit 3
    fi
    SPECI_CARGO_FEATURES=cuda bash scripts/cargo.sh build --bin speci
    mkdir -p .gpu
    strip -o .gpu/speci target/debug/speci
    git rev-parse HEAD > .gpu/COMMIT
    ls -la .gpu
    echo "now: run(command=\"bash scripts/gpu_check.sh run\", carry=[\".gpu\"], timeout_s=540)"
    ;;
  run)
    out="${OUT:-$root/.gpu/out}"
    mkdir -p "$out"
    [ -x .gpu/speci ] || { echo "no .gpu/speci: run 'bash scripts/gpu_check.sh prepare' on the build machine first" >&2; exit 2; }
    echo "binary built from $(cat .gpu/COMMIT 2>/dev/null || echo 'unknown commit')"
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
    export SPECI_CONFIGS="$root/configs" SPECI_GOLDEN="$root/golden"
    status=0
    timeout 240 .gpu/speci parity --golden --device cuda --out "$out/parity_golden_cuda.md" > "$out/parity_golden_cuda.log" 2>&1 || status=$?
    tail -5 "$out/parity_golden_cuda.log"
    cores="$(nproc)"
    timeout 240 .gpu/speci bench model --device cuda --no-torch --size tiny,quick,paper --threads "$cores" \
      --note "burn CUDA backend on $(head -2 "$out/gpu.txt" | tail -1), Rust only" --out "$out/bench_cuda.md" || status=$?
    timeout 120 .gpu/speci bench model --device flex --no-torch --size quick,paper --threads "$cores" \
      --note "burn Flex with our CPU kernels on the GPU machine's $cores cores, for comparison" --out "$out/bench_flex.md" || status=$?
    exit "$status"
    ;;
  *)
    echo "usage: bash scripts/gpu_check.sh check | prepare | run" >&2
    exit 2
    ;;
esac
