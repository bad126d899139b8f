#!/usr/bin/env bash
# The main job. Until the simulator, the Rust model and the lifelong engine exist, this runs the
# most complete real job there is: it regenerates the golden tensors from the PyTorch reference
# into a scratch directory and checks them bit-for-bit against golden/ (what every Rust parity
# test rests on), then prints the resolved configurations of both variants. It prints no results.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-$PWD/.venv}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
echo "reproduce: regenerating golden tensors (python -m speci_ref.golden) into $out"
(cd reference_py && "$VENV/bin/python" -m speci_ref.golden --out "$out" --check ../golden)
for v in paper official; do
  echo "reproduce: resolved config, speci / quick / $v:"
  bash scripts/cargo.sh run -q --bin speci -- config --size quick --variant "$v"
done
echo "reproduce: not yet available: simulator benchmark, training, paper tables (see README.md status)."
