#!/usr/bin/env bash
# cargo with the project's one feature set and the run-time library paths it needs, so that
# tests, runs and benches share one build (nothing compiles twice for another feature set):
#   bash scripts/cargo.sh test --test sim_env
#   bash scripts/cargo.sh run -- render --suite libero_object --task 0
# Features: `python` (pyo3 embeds the venv's interpreter for live parity) and `mujoco`
# (mujoco-rs links third_party/mujoco/lib/libmujoco.so.3.17.0, put there by scripts/setup.sh).
# Override with SPECI_CARGO_FEATURES (e.g. "" for a plain build without Python or MuJoCo).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${VENV:-$root/.venv}"
# Resolved paths: pyo3 and mujoco-rs rebuild whenever these variables change, so every checkout
# (worktrees with symlinked .venv/third_party included) must pass the same strings.
export PYO3_PYTHON="$(realpath "$VENV/bin/python")"
export MUJOCO_DYNAMIC_LINK_DIR="$(realpath "$root/third_party/mujoco/lib")"
py_libdir="$("$PYO3_PYTHON" -c 'import sysconfig; print(sysconfig.get_config_var("LIBDIR"))')"
export LD_LIBRARY_PATH="$MUJOCO_DYNAMIC_LINK_DIR:$py_libdir${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
features="${SPECI_CARGO_FEATURES-python,mujoco}"
sub="$1"; shift
exec "${CARGO:-cargo}" "$sub" --features "$features" "$@"
