"""Option lists that a library stage and the pipeline's settings both name, declared once.

The action codec's ``mode`` and the transformer policy's ``sampling`` are ``langqd.model``
options, but the pipeline validates its TOML settings without importing torch (which
``langqd.model`` does), so their ``Literal`` types live here and both sides import them.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["CODEC_MODES", "SAMPLINGS", "CodecMode", "Sampling"]

CodecMode = Literal["per_dim", "joint"]
"""How the action codec clusters: k-means per action dimension, or jointly over both."""
CODEC_MODES: tuple[CodecMode, ...] = get_args(CodecMode)

Sampling = Literal["sample", "argmax", "nucleus"]
"""How the transformer policy picks a cluster per head: sampled, the most likely, or nucleus."""
SAMPLINGS: tuple[Sampling, ...] = get_args(Sampling)
