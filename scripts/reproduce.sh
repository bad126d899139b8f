#!/usr/bin/env bash
# The main job. The policies do not learn the tasks yet at a CPU budget (reports/learnability.md),
# so no paper table is reproduced; this runs the most complete real jobs there are: it regenerates
# the golden tensors from the PyTorch reference and checks them bit-for-bit against golden/, runs
# the live Rust-vs-PyTorch parity table, the simulator (the contact sheet of all 40 tasks, the
# scripted-expert success table, the simulator speed survey), then the lifelong engine at the
# `smoke` protocol (machinery, not learning) and the report from its results table. Outputs go to
# results/reproduce/ (git-ignored); nothing is printed that was not computed in this run.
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
res="results/reproduce"
mkdir -p "$res"
speci() { bash scripts/cargo.sh run -q --bin speci -- "$@"; }
echo "reproduce: live parity with the reference (speci parity)"
speci parity --out "$res/parity.md" | tail -n 3
echo "reproduce: contact sheet of the 40 tasks (speci render --contact-sheet)"
speci render --contact-sheet --out "$res/contact_sheet.png"
echo "reproduce: scripted-expert success, 40 tasks x 10 seeds (speci experts)"
speci experts --seeds 10 --out "$res/experts" | grep -E "^Total|\.(csv|md)$"
echo "reproduce: simulator speed (speci bench sim)"
speci bench sim --out "$res/bench_sim.md" | tail -n 1
echo "reproduce: the lifelong engine at the smoke protocol (speci train; machinery, not learning)"
rm -rf "$res/runs" "$res/results.parquet"
mkdir -p "$res/runs"
for algo in er tsp; do
  speci train --suite libero_object --algo "$algo" --protocol smoke --tasks 0,1 --quiet \
    --out "$res/runs/smoke-$algo" --results "$res/results.parquet" 2> "$res/runs/smoke-$algo.log" \
    | grep -E "^  (after|NBT|time)"
done
echo "reproduce: the report from those rows (speci report)"
speci report --results "$res/results.parquet" --out "$res/report" | tail -n 2
echo "reproduce: not yet available: the paper's tables at a protocol where the policies learn (reports/learnability.md)."

