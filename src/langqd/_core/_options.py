"""Option lists that a library stage and the pipeline's settings both name, declared once.

The action codec's ``mode`` and the transformer policy's ``sampling`` are ``langqd.model``
options, but the pipeline validates its TOML settings without importing torch (which
``langqd.model`` does), so their ``Literal`` types live here and both sides import them.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = [
    "CHECKPOINTS",
    "CODEC_MODES",
    "RELABEL_TEXTS",
    "SAMPLINGS",
    "Checkpoint",
    "CodecMode",
    "RelabelText",
    "Sampling",
]

CodecMode = Literal["per_dim", "joint"]
"""How the action codec clusters: k-means per action dimension, or jointly over both."""
CODEC_MODES: tuple[CodecMode, ...] = get_args(CodecMode)

Sampling = Literal["sample", "argmax", "nucleus"]
"""How the transformer policy picks a cluster per head: sampled, the most likely, or nucleus."""
SAMPLINGS: tuple[Sampling, ...] = get_args(Sampling)

Checkpoint = Literal["best", "final"]
"""Which weights of a training run: the best by its validation criterion, or the last."""
CHECKPOINTS: tuple[Checkpoint, ...] = get_args(Checkpoint)

RelabelText = Literal["drop", "keep"]
"""What a hindsight-relabelled goal keeps of its trajectory's prompt: nothing, or the prompt."""
RELABEL_TEXTS: tuple[RelabelText, ...] = get_args(RelabelText)
