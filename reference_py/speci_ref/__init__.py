"""speci_ref: the PyTorch (CPU) reference implementation of SPECI, both variants.

Layout mirrors the paper's Figure 2: ``perception`` (image encoder with FiLM, language and
proprio tokens) -> ``codebook`` + ``decoders`` (skill inference with prefix-tuning) ->
``decoders`` (action execution) -> ``gmm`` head, plus ``mode_approx``. Policies live one per
file under ``policies/``; ``golden`` writes the golden tensors the Rust tests compare with.
"""
from .config import ConfigError, ResolvedConfig, resolve  # noqa: F401

__all__ = ["ConfigError", "ResolvedConfig", "resolve"]
