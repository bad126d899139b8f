"""SPECI: perception -> skill inference (codebook + prefix-tuning) -> action execution -> GMM.

Paper Sec. III, Fig. 2; reference_spec.md §2. The three ablation switches of Table III
(``hier``, ``codebook``, ``mode_approx``) build every combination:

* skill decoder (codebook and/or mode approximation) or a plain decoder as the first stage;
* with ``hier`` a second, action-execution decoder (the PE is added again before it);
* the head reads the language-slot token (index 0) of every step.
Parameter names are the authors' state-dict keys (``CP_U.weight``, ``prompt.e_k_0``,
``temporal_transformer_skill.layers.0.1.qkv.weight``, ...).
"""
from __future__ import annotations

import torch
from torch import nn

from ..codebook import SkillCodebook
from ..config import ResolvedConfig
from ..decoders import ActionDecoder, SkillDecoder
from ..gmm import GMMHead
from ..mode_approx import ModeApprox
from ..perception import add_perception, spatial_encode
from ..temporal import SinusoidalPositionEncoding, block_causal_mask
from .common import ACTION_DIM, LatentQueue, PolicyBase, with_time_axis

TOKENS_PER_STEP = 5


class SpeciPolicy(PolicyBase):
    def __init__(self, cfg: ResolvedConfig, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.cfg = cfg
        s, ab = cfg.size, cfg.ablation
        E = s.embed_size
        ma = ModeApprox(cfg) if ab.mode_approx else None
        # The factors live at policy level under the code's names; `ma` itself is not a submodule.
        object.__setattr__(self, "ma", ma)
        if ma is not None:
            self.CP_U, self.CP_V = ma.CP_U, ma.CP_V
            if ma.form == "tucker":
                self.CP_C = ma.CP_C
            else:
                self.CP_lambda = ma.CP_lambda
        add_perception(self, cfg, E)
        self.temporal_position_encoding_fn = SinusoidalPositionEncoding(E)
        first_is_skill = ab.codebook or ab.mode_approx
        first = SkillDecoder(cfg, ma, with_prompts=ab.codebook) if first_is_skill else ActionDecoder(cfg, None)
        if ab.hier:
            self.temporal_transformer_skill = first
            self.temporal_transformer_action = ActionDecoder(cfg, ma)
        else:
            self.temporal_transformer = first
        if ab.codebook:
            self.prompt = SkillCodebook(cfg, torch.Generator().manual_seed(seed + 1))
        self.policy_head = GMMHead(E, ACTION_DIM, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std)
        self.queue = LatentQueue(s.seq_len, cfg.switches.queue_padding)
        self.last_alphas: list[torch.Tensor] = []

    # -- task boundaries -------------------------------------------------------------------
    def start_task(self, task: int) -> None:
        """Codebook expansion for task k (Gram-Schmidt) and the task's mode factors."""
        if self.cfg.ablation.codebook:
            self.prompt.expand(task)
        if self.ma is not None:
            self.ma.set_task(task)

    def start_multitask(self) -> None:
        """All tasks at once (the Multitask upper bound): see SkillCodebook.start_multitask."""
        if self.cfg.ablation.codebook:
            self.prompt.start_multitask()

    def set_eval_task(self, task: int) -> None:
        """Evaluation of task j picks its task-specific factors Q^j, lambda^j by ground-truth id."""
        if self.ma is not None:
            self.ma.set_task(task)

    # -- forward ---------------------------------------------------------------------------
    def encode(self, obs: dict, task_emb: torch.Tensor) -> torch.Tensor:
        return spatial_encode(self, obs, task_emb)

    def decode(self, tokens: torch.Tensor, train: bool):
        """tokens (B, T, 5, E) -> (h (B, T, E) at the language slot, prompt loss)."""
        B, T, M, E = tokens.shape
        pe = self.temporal_position_encoding_fn(T)[None, :, None, :]
        x = (tokens + pe).reshape(B, T * M, E)
        first = self.temporal_transformer_skill if self.cfg.ablation.hier else self.temporal_transformer
        aux = x.new_zeros(())
        if isinstance(first, SkillDecoder):
            x, aux, self.last_alphas = first(x, M, self.ma, getattr(self, "prompt", None), train)
        else:
            x = first(x, block_causal_mask(T, M), None)
        if self.cfg.ablation.hier:
            x = (x.reshape(B, T, M, E) + pe).reshape(B, T * M, E)
            x = self.temporal_transformer_action(x, block_causal_mask(T, M), self.ma)
        return x.reshape(B, T, M, E)[:, :, 0], aux

    def head_params(self, batch: dict, train: bool):
        h, aux = self.decode(self.encode(batch["obs"], batch["task_emb"]), train)
        return self.policy_head(h), aux

    def step_head_params(self, obs: dict, task_emb: torch.Tensor):
        """get_action: encode one step, push it on the latent queue, decode, read the last step."""
        z = self.encode(with_time_axis(obs), task_emb)
        window = self.queue.push(z)
        h, _ = self.decode(window, train=False)
        return self.policy_head(h[:, -1])

    def reset(self) -> None:
        self.queue.reset()
