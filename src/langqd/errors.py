"""The langqd error hierarchy: every message says what went wrong and how to fix it."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

__all__ = [
    "ConfigError",
    "DependencyError",
    "FormatError",
    "IncompleteStageError",
    "InputError",
    "LangQDError",
    "LayoutError",
]


class LangQDError(Exception):
    """Base class of every error raised on purpose by langqd."""


class ConfigError(LangQDError, ValueError):
    """A configuration or argument value is invalid; the message names it and what is allowed."""


class LayoutError(ConfigError):
    """A maze layout is inconsistent (start inside a wall, objects outside the maze, ...)."""


class DependencyError(LangQDError, ImportError):
    """An installed third-party package is outside the version range langqd was tested with.

    The message names the package, the version found and the supported range, with the
    ``pip install`` line that fixes it; raised when the module that needs the package is imported.
    """


class FormatError(LangQDError):
    """A file on disk is truncated, foreign, or of an unsupported format version."""


class InputError(LangQDError, ValueError):
    """An argument passed at run time (an action, an array, a prompt) has the wrong shape or value."""


class IncompleteStageError(LangQDError):
    """A stage ran to its end but left items undone (e.g. trajectories the LLM never described).

    Raised after the stage wrote its outputs and a manifest with status ``"incomplete"``, so
    nothing is lost and nothing passes silently: ``directory`` is the stage directory,
    ``missing`` of ``total`` items are undone, ``errors`` maps each error class name to how
    many items it left undone. Running the stage again with ``--resume`` (``resume=True``)
    asks again for exactly those items. The ``langqd`` command prints the message (one line)
    and exits with status 1.
    """

    def __init__(
        self,
        message: str,
        *,
        stage: str,
        directory: Path,
        missing: int,
        total: int,
        errors: Mapping[str, int],
    ) -> None:
        super().__init__(message)
        self.stage = stage
        self.directory = directory
        self.missing = missing
        self.total = total
        self.errors = dict(errors)
