"""Load a checkpoint written by the Rust port into the PyTorch reference and compare outputs.

    python -m speci_ref.checkpoint --case CFG.json CKPT.safetensors IO.safetensors N [--case ...] [--tol 1e-5]

Each ``--case`` is checked in turn (one interpreter start for all of them).
``CFG.json`` is the resolved config (Rust ``ResolvedConfig::to_json``, the same schema as
``ResolvedConfig.to_dict``). The policy is built from it, its codebook expanded for tasks 1..N as
training would have left it (N expansions), then the checkpoint is loaded with ``strict=True`` (every key, and
every shape, must match). ``IO.safetensors`` holds the inputs of one eval-mode forward over a
window (``input.<observation key>`` (B, T, ...), ``input.task_emb``) and Rust's outputs
(``output.means``, ``output.stds``, ``output.logits``). Prints one JSON line per case with the
max-abs difference of each output, and exits 1 when one exceeds ``--tol`` (used by
tests/model_checkpoint.rs).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

from .config import ResolvedConfig
from .policies import build_policy

OBS_KEYS = ("agentview_rgb", "eye_in_hand_rgb", "joint_states", "gripper_states")


def compare(config: Path, checkpoint: Path, io: Path, tasks: int) -> dict[str, float]:
    cfg = ResolvedConfig.from_dict(json.loads(config.read_text()))
    policy = build_policy(cfg, 0)
    start_task = getattr(policy, "start_task", lambda k: None)   # the baselines have no codebook
    for k in range(1, tasks + 1):
        start_task(k)
    policy.load_state_dict(load_file(str(checkpoint)), strict=True)
    policy.eval()
    t = load_file(str(io))
    batch = {"obs": {k: t[f"input.{k}"] for k in OBS_KEYS}, "task_emb": t["input.task_emb"]}
    with torch.no_grad():
        (means, stds, logits), _ = policy.head_params(batch, train=False)
    ours = {"means": means, "stds": stds, "logits": logits}
    return {k: (v - t[f"output.{k}"]).abs().max().item() for k, v in ours.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", nargs=4, action="append", required=True, metavar=("CONFIG", "CHECKPOINT", "IO", "TASKS"),
                    help="resolved config JSON, checkpoint, inputs/outputs, codebook expansions it was saved after")
    ap.add_argument("--tol", type=float, default=1e-5)
    args = ap.parse_args()
    worst = 0.0
    for config, checkpoint, io, tasks in args.case:
        errors = compare(Path(config), Path(checkpoint), Path(io), int(tasks))
        print(json.dumps({"checkpoint": checkpoint, **errors}))
        worst = max(worst, *errors.values())
    sys.exit(0 if worst <= args.tol else 1)


if __name__ == "__main__":
    main()
