"""The ``langqd`` command line: one subcommand per pipeline stage, ``demo`` and ``config show``.

Every stage subcommand reads its settings from the ``[<stage>]`` table of ``--config FILE``
over ``--preset`` (default: the paper's settings), checks them before any work (a bad value
exits with status 2 and a message naming the field, the value and what is allowed), reads
the previous stage's directory and writes its own into ``--out``. The parser is built from
the table :data:`COMMANDS`, so a new subcommand is one more entry.

The package splits it by job: ``_stages`` (the stage subcommands and :data:`COMMANDS`),
``_commands`` and ``_export`` (the other commands), ``_parser`` (:func:`build_parser`) and
``_main`` (:func:`main`, the ``langqd`` entry point).
"""

from __future__ import annotations

from langqd.cli._main import main
from langqd.cli._parser import build_parser
from langqd.cli._stages import COMMANDS, InputFlag, StageCommand

__all__ = ["COMMANDS", "InputFlag", "StageCommand", "build_parser", "main"]
