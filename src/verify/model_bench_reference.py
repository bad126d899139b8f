"""The PyTorch side of `speci bench model` (src/verify/model_bench.rs), run inside the Rust process.

`ModelBench(args, tensors)` builds the reference policy for `args` (size, variant, seed), loads the
Rust policy's initial state dict (`param.*`, strict) and keeps the shared inputs; each case method
runs once and returns its wall time in seconds (time.perf_counter around the work only).
"""
import time

import torch

from speci_ref import train
from speci_ref.config import resolve
from speci_ref.policies import build_policy


class ModelBench:
    def __init__(self, args, tensors):
        torch.set_num_threads(int(args["threads"]))
        cfg = resolve("speci", args["size"], args["variant"])
        self.policy = build_policy(cfg, int(args["seed"]))
        state = {k[len("param."):]: v for k, v in tensors.items() if k.startswith("param.")}
        self.policy.load_state_dict(state, strict=True)
        self.policy.set_eval_task(0)
        self.optimizer = train.make_optimizer(self.policy)
        obs = {k: tensors[f"input.{k}"] for k in ("agentview_rgb", "eye_in_hand_rgb", "joint_states", "gripper_states")}
        self.batch = {"obs": obs, "task_emb": tensors["input.task_emb"], "actions": tensors["input.actions"]}
        self.step_obs = {k: tensors[f"input.step.{k}"] for k in obs}
        self.step_emb = tensors["input.step.task_emb"]
        self.policy.reset()

    def forward(self):
        self.policy.train()
        start = time.perf_counter()
        with torch.no_grad():
            total, _, _ = self.policy.loss(self.batch, train=True)
            value = total.item()
        return time.perf_counter() - start, value

    def train_step(self):
        self.policy.train()
        start = time.perf_counter()
        value, _ = train.train_step(self.policy, self.optimizer, self.batch)
        return time.perf_counter() - start, value

    def inference(self):
        self.policy.eval()
        start = time.perf_counter()
        with torch.no_grad():
            means, _, _ = self.policy.step_head_params(self.step_obs, self.step_emb)
            value = means[0, 0, 0].item()
        return time.perf_counter() - start, value


def version():
    return torch.__version__
