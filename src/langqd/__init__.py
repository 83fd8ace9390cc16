"""langqd: language-grounded generative Quality-Diversity.

The pipeline lives in subpackages, one per stage, in dependency order:
``envs`` (semantic maze), ``qd`` (repertoires), ``annotate``, ``llm``, ``model``
and ``evaluate``; ``pipeline`` runs them as stages on disk (what the ``langqd``
command calls). Subpackages load lazily (PEP 562), so ``import langqd`` is fast
and never imports torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0.dev0"

_SUBPACKAGES = ("envs", "qd", "annotate", "llm", "plan", "model", "evaluate", "pipeline", "errors")

__all__ = ["__version__", *_SUBPACKAGES]

if TYPE_CHECKING:  # pragma: no cover - imported for type checkers only
    from langqd import envs as envs
    from langqd import errors as errors


def __getattr__(name: str) -> Any:
    """Import a subpackage on first attribute access."""
    if name in _SUBPACKAGES:
        module = importlib.import_module(f"langqd.{name}")
        globals()[name] = module
        return module
    raise AttributeError(f"module 'langqd' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
