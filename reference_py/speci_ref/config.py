"""Model configuration shared with Rust (`src/config/`): size presets and variant switches.

A resolved config = a size preset (``configs/model/<size>.toml``) + a variant
(``configs/variants/<variant>.toml``, one switch per item of reference_spec.md section 7) +
the ablation switches of the paper's Table III (``hier``, ``codebook``, ``mode_approx``).
Resolution order: variant switches, then the size preset's overrides (only ``ma_rank``).
Unknown fields and invalid values raise :class:`ConfigError` naming the file and the field,
exactly as the Rust side does.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

POLICIES = ("speci", "resnet_t", "resnet_rnn", "vit_t")
SIZES = ("tiny", "quick", "cpu", "paper")
VARIANTS = ("paper", "official")

CONFIGS_DIR = Path(os.environ.get("SPECI_CONFIGS", Path(__file__).resolve().parents[2] / "configs"))


class ConfigError(ValueError):
    """A configuration file is missing, malformed or holds an invalid value."""


@dataclass(frozen=True)
class ModelSize:
    size: str
    embed_size: int
    num_heads: int
    head_output_size: int
    mlp_hidden_size: int
    num_layers: int
    dropout: float
    seq_len: int
    image_size: int
    resnet_width: int
    text_dim: int
    skills_per_task: int
    n_tasks: int
    prompt_length: int
    top_c: int
    gmm_hidden: int
    gmm_layers: int
    gmm_modes: int
    gmm_min_std: float
    rnn_hidden: int
    rnn_layers: int
    rnn_image_dim: int
    rnn_lang_dim: int
    resnet_t_layers: int
    vit_patch_embed: int
    vit_spatial_layers: int
    vit_spatial_heads: int
    vit_spatial_head_size: int
    vit_spatial_mlp: int
    vit_temporal_embed: int
    vit_temporal_layers: int
    vit_temporal_heads: int
    vit_temporal_head_size: int
    vit_temporal_mlp: int
    ma_rank: int | None = None

    def validate(self, path: Path) -> None:
        def bad(name: str, msg: str) -> ConfigError:
            return ConfigError(f"{path}: field `{name}`: {msg}")

        if self.num_heads * self.head_output_size != self.embed_size:
            raise bad("head_output_size",
                      f"num_heads ({self.num_heads}) x head_output_size ({self.head_output_size}) "
                      f"must equal embed_size ({self.embed_size})")
        if self.embed_size % 2:
            raise bad("embed_size", f"must be even (sinusoidal encoding, keypoints), got {self.embed_size}")
        if self.prompt_length != 2:
            raise bad("prompt_length", f"must be 2 (one key and one value prefix), got {self.prompt_length}")
        if min(self.top_c, self.skills_per_task, self.n_tasks) <= 0:
            raise bad("top_c", "top_c, skills_per_task and n_tasks must be positive")
        if self.n_tasks * self.skills_per_task > self.embed_size:
            raise bad("embed_size",
                      f"n_tasks ({self.n_tasks}) x skills_per_task ({self.skills_per_task}) orthonormal codebook "
                      f"rows do not fit in embed_size ({self.embed_size}) dimensions")
        if not 0.0 <= self.dropout < 1.0:
            raise bad("dropout", f"must be in [0, 1), got {self.dropout}")
        if self.image_size < 16 or self.image_size % 16:
            raise bad("image_size", f"must be a positive multiple of 16, got {self.image_size}")


@dataclass(frozen=True)
class Switches:
    """One field per item of reference_spec.md section 7 (documented in configs/README.md)."""
    prompt_task_count: str   # §7.1  "actual" | "hardcoded"
    optimize_prompts: bool   # §7.2
    ortho_mu: float          # §7.6
    ma_rank: int             # §7.7
    ma_form: str             # §7.8  "cp" | "tucker"
    ma_on_mlp: bool          # §7.9
    ma_task_specific: bool   # §7.10
    ma_init: str             # §7.11 "paper" | "code"
    cp_mlp_dropout: float    # §7.12
    prompt_mask: str         # §7.13 "aligned" | "misaligned"
    prefix: str              # §7.14 "per_token" | "pooled"
    prompt_query: str        # §7.15 "residual" | "state_embedding"
    pretrained: bool         # §7.17
    queue_padding: str       # §7.26 "repeat_first" | "grow"
    rnn_stateful_eval: bool  # §7.28
    instruction_text: str    # §7.29 "filename" | "bddl"

    CHOICES = {
        "prompt_task_count": ("actual", "hardcoded"),
        "ma_form": ("cp", "tucker"),
        "ma_init": ("paper", "code"),
        "prompt_mask": ("aligned", "misaligned"),
        "prefix": ("per_token", "pooled"),
        "prompt_query": ("residual", "state_embedding"),
        "queue_padding": ("repeat_first", "grow"),
        "instruction_text": ("filename", "bddl"),
    }

    def validate(self, path: Path) -> None:
        for name, choices in self.CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                raise ConfigError(f"{path}: field `switches.{name}`: expected one of {', '.join(choices)}, got {value!r}")
        if self.ortho_mu < 0:
            raise ConfigError(f"{path}: field `switches.ortho_mu`: must be >= 0, got {self.ortho_mu}")
        if self.ma_rank <= 0:
            raise ConfigError(f"{path}: field `switches.ma_rank`: must be positive")
        if not 0.0 <= self.cp_mlp_dropout < 1.0:
            raise ConfigError(f"{path}: field `switches.cp_mlp_dropout`: must be in [0, 1), got {self.cp_mlp_dropout}")
        if self.pretrained:
            raise ConfigError(f"{path}: field `switches.pretrained`: ImageNet weights cannot be obtained offline; "
                              "set pretrained = false")
        if self.prefix == "pooled" and self.prompt_mask == "misaligned":
            # The code's mask reads its 2N columns as one prefix per token (§7.13, §7.14).
            raise ConfigError(f"{path}: field `switches.prefix`: `pooled` needs prompt_mask = \"aligned\": "
                              "the code's misaligned mask assumes one prefix per token")


@dataclass(frozen=True)
class LifelongSwitches:
    er_buffer: str                  # §7.19 "trajectories" | "windows"
    er_memories: int
    early_stop: str                 # §7.20 "paper" | "code"
    c_kk: str                       # §7.21 "curve_max" | "reevaluated"
    packnet_freeze_bias_norm: bool  # §7.27
    seeds: list[int]                # §7.22


@dataclass(frozen=True)
class Ablation:
    """Table III: which SPECI modules are present."""
    hier: bool = True
    codebook: bool = True
    mode_approx: bool = True


@dataclass(frozen=True)
class ResolvedConfig:
    policy: str
    size: ModelSize
    variant: str
    switches: Switches
    lifelong: LifelongSwitches
    ablation: Ablation = field(default_factory=Ablation)

    @property
    def pool_size(self) -> int:
        return self.size.skills_per_task * self.size.n_tasks

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def with_switches(self, **changes: Any) -> "ResolvedConfig":
        """A copy with some switches changed (validated like a file)."""
        new = dataclasses.replace(self.switches, **changes)
        new.validate(Path("<override>"))
        return dataclasses.replace(self, switches=new)

    def with_ablation(self, **changes: bool) -> "ResolvedConfig":
        return dataclasses.replace(self, ablation=dataclasses.replace(self.ablation, **changes))

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "ResolvedConfig":
        return ResolvedConfig(
            policy=d["policy"], size=ModelSize(**d["size"]), variant=d["variant"],
            switches=Switches(**d["switches"]), lifelong=LifelongSwitches(**d["lifelong"]),
            ablation=Ablation(**d["ablation"]))


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: {e}") from e


def _build(cls, table: dict[str, Any], path: Path, prefix: str = ""):
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown field `{prefix}{unknown[0]}` (expected: {', '.join(sorted(known))})")
    required = {f.name for f in fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    missing = sorted(required - set(table))
    if missing:
        raise ConfigError(f"{path}: missing field `{prefix}{missing[0]}`")
    for f in fields(cls):
        if f.name in table:
            _check_type(f, table[f.name], path, prefix)
    return cls(**table)


def _check_type(f: dataclasses.Field, value: Any, path: Path, prefix: str) -> None:
    want = str(f.type)
    ok = {"int": isinstance(value, int) and not isinstance(value, bool),
          "float": isinstance(value, (int, float)) and not isinstance(value, bool),
          "bool": isinstance(value, bool),
          "str": isinstance(value, str),
          "list[int]": isinstance(value, list) and all(isinstance(v, int) for v in value),
          "int | None": value is None or (isinstance(value, int) and not isinstance(value, bool))}.get(want, True)
    if not ok:
        raise ConfigError(f"{path}: field `{prefix}{f.name}`: expected {want}, got {value!r}")


def load_size(path: Path) -> ModelSize:
    size = _build(ModelSize, _read_toml(path), path)
    size.validate(path)
    return size


def load_variant(path: Path) -> tuple[str, Switches, LifelongSwitches]:
    table = _read_toml(path)
    unknown = sorted(set(table) - {"variant", "switches", "lifelong"})
    if unknown:
        raise ConfigError(f"{path}: unknown field `{unknown[0]}` (expected: lifelong, switches, variant)")
    for key in ("variant", "switches", "lifelong"):
        if key not in table:
            raise ConfigError(f"{path}: missing field `{key}`")
    switches = _build(Switches, table["switches"], path, "switches.")
    switches.validate(path)
    lifelong = _build(LifelongSwitches, table["lifelong"], path, "lifelong.")
    return table["variant"], switches, lifelong


def resolve(policy: str = "speci", size: str = "tiny", variant: str = "paper",
            ablation: Ablation | None = None, configs_dir: Path | None = None) -> ResolvedConfig:
    """Resolve `policy` at `size` in `variant` (the same rules as `speci::config::ResolvedConfig::resolve`)."""
    for kind, name, options in (("policy", policy, POLICIES), ("size", size, SIZES), ("variant", variant, VARIANTS)):
        if name not in options:
            raise ConfigError(f"unknown {kind} `{name}`: expected one of {', '.join(options)}")
    root = Path(configs_dir) if configs_dir is not None else CONFIGS_DIR
    size_path = root / "model" / f"{size}.toml"
    model_size = load_size(size_path)
    name, switches, lifelong = load_variant(root / "variants" / f"{variant}.toml")
    if model_size.ma_rank is not None:
        switches = dataclasses.replace(switches, ma_rank=model_size.ma_rank)
    cfg = ResolvedConfig(policy, model_size, name, switches, lifelong, ablation or Ablation())
    s = cfg.size
    if cfg.ablation.mode_approx and switches.ma_on_mlp and s.mlp_hidden_size != 4 * s.embed_size:
        raise ConfigError(f"{size_path}: field `mlp_hidden_size`: mode approximation on the MLPs needs "
                          f"mlp_hidden_size = 4 x embed_size = {4 * s.embed_size}, got {s.mlp_hidden_size}")
    return cfg
