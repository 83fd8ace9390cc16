"""The bookkeeping of one stage run: its inputs hashed, the resume check, the manifest written."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from langqd._core._io import atomic_write_json
from langqd._core._validate import check_int
from langqd.errors import ConfigError, FormatError
from langqd.pipeline._manifest import (
    MANIFEST_FILE,
    Manifest,
    Status,
    now_utc,
    output_records,
    read_manifest,
    verify_stage_files,
    versions,
)
from langqd.pipeline._stage_config import StageConfig

__all__ = ["StageInput", "StageRun"]


@dataclass(frozen=True, slots=True)
class StageInput:
    """One input of a stage: a stage directory and the files of it the stage reads (hashed into the manifest)."""

    directory: Path
    files: Sequence[str]

    def record(self, out: Path) -> dict[str, Any]:
        """The manifest entry: relative directory, its stage, and the SHA-256 of every file.

        Every file is first checked against the input stage's manifest (:func:`verify_stage_files`).
        """
        manifest = read_manifest(self.directory)
        hashes = verify_stage_files(manifest, self.files)
        return {
            "dir": os.path.relpath(self.directory.resolve(), out.resolve()),
            "stage": manifest.stage,
            "files": hashes,
        }


def _with_defaults(old: Any, defaults: Any) -> Any:
    """``old`` with the settings it lacks taken from ``defaults`` (recursively).

    A directory written before a setting existed ran with that setting's default, so a resume
    with the default is the same run; another value is still a difference.
    """
    if not (isinstance(old, dict) and isinstance(defaults, dict)):
        return old
    filled = {key: _with_defaults(value, defaults.get(key)) for key, value in old.items()}
    for key, value in defaults.items():
        filled.setdefault(key, value)
    return filled


def _differences(old: Any, new: Any, prefix: str) -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        found: list[str] = []
        for key in sorted(set(old) | set(new)):
            found += _differences(old.get(key, "(absent)"), new.get(key, "(absent)"), f"{prefix}.{key}")
        return found
    return [] if old == new else [f"{prefix}: {old!r} in the directory, {new!r} now"]


class StageRun:
    """The bookkeeping of one stage run: resume checks, the manifest, timings.

    :meth:`prepare` checks ``out`` (empty, or a resumable run of the same stage, configuration,
    seed and inputs) and writes nothing; :attr:`done` then says whether the stage already
    finished. :meth:`start` writes the ``running`` manifest, :meth:`complete` the final one.
    """

    def __init__(
        self,
        stage: str,
        config: StageConfig,
        *,
        out: Path,
        seed: int,
        inputs: Mapping[str, StageInput],
        previous: Manifest | None,
    ) -> None:
        self.stage = stage
        self.config = config
        self.out = out
        self.seed = seed
        self._inputs = {name: item.record(out) for name, item in inputs.items()}
        self.previous = previous
        self._clock = time.perf_counter()

    @classmethod
    def prepare(
        cls,
        stage: str,
        config: StageConfig,
        *,
        out: str | os.PathLike[str],
        seed: int,
        resume: bool,
        inputs: Mapping[str, StageInput] | None = None,
    ) -> StageRun:
        """Check that the stage may run into ``out``; raise :class:`ConfigError` (and write nothing) if not."""
        if not isinstance(config, StageConfig) or config.stage != stage:
            raise ConfigError(f"the {stage} stage needs its own configuration class, got {type(config).__name__}")
        check_int(seed, "seed", minimum=0)
        folder = Path(out)
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"the output directory {folder} is a file; pass a directory path")
        previous: Manifest | None = None
        if folder.is_dir() and any(folder.iterdir()):
            if not resume:
                raise ConfigError(
                    f"{folder} is not empty: pass --resume (resume=True) to continue it, "
                    "or choose a new output directory"
                )
            try:
                previous = read_manifest(folder)
            except FormatError as exc:
                raise ConfigError(f"cannot resume {folder}: {exc}") from None
        run = cls(stage, config, out=folder, seed=seed, inputs=inputs or {}, previous=previous)
        if previous is not None:
            problems = []
            if previous.stage != stage:
                problems.append(f"stage: {previous.stage!r} in the directory, {stage!r} now")
            defaults = type(config).create().to_json()
            runtime = set(config.RUNTIME_FIELDS)  # how the stage runs, not what it computes: may change on resume
            recorded = type(config).upgrade_recorded(previous.config)  # settings that moved since it was written
            old_config = {k: v for k, v in _with_defaults(recorded, defaults).items() if k not in runtime}
            new_config = {k: v for k, v in config.to_json().items() if k not in runtime}
            problems += _differences(old_config, new_config, "config")
            if previous.seed != seed:
                problems.append(f"seed: {previous.seed} in the directory, {seed} now")
            old_inputs = {k: {"stage": v.get("stage"), "files": v.get("files")} for k, v in previous.inputs.items()}
            new_inputs = {k: {"stage": v["stage"], "files": v["files"]} for k, v in run._inputs.items()}
            problems += _differences(old_inputs, new_inputs, "inputs")
            if problems:
                raise ConfigError(
                    f"cannot resume {folder}: it was made with other settings ({'; '.join(problems[:6])}"
                    f"{'; ...' if len(problems) > 6 else ''}); resume with the same settings "
                    "or use a new output directory"
                )
        return run

    @property
    def done(self) -> bool:
        """Whether ``out`` already holds the complete output of this very run (nothing to do).

        An ``"incomplete"`` stage is not done: a resume runs it again for what is missing.
        """
        return self.previous is not None and self.previous.complete

    def _write(self, status: Status, outputs: Mapping[str, str], summary: Mapping[str, Any]) -> Manifest:
        before = self.previous.elapsed_s if self.previous is not None else 0.0
        manifest = Manifest(
            stage=self.stage,
            status=status,
            config=self.config.to_json(),
            seed=self.seed,
            versions=versions(),
            inputs=self._inputs,
            outputs=dict(outputs),
            summary=dict(summary),
            started=self.previous.started if self.previous is not None else now_utc(),
            finished=now_utc() if status != "running" else None,
            elapsed_s=round(before + time.perf_counter() - self._clock, 3),
            directory=self.out,
            files=output_records(self.out, self.stage, outputs) if status != "running" else {},
        )
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.out / MANIFEST_FILE, manifest.to_json())
        return manifest

    def start(self) -> None:
        """Create ``out`` and write the ``running`` manifest (keeping the first start time on resume)."""
        self._clock = time.perf_counter()
        self._write("running", {}, {})
        # a later crash then resumes with the time spent so far counted once
        self.previous = read_manifest(self.out) if self.previous is None else self.previous

    def complete(self, outputs: Mapping[str, str], summary: Mapping[str, Any]) -> Manifest:
        """Write the ``complete`` manifest with the stage's outputs and summary."""
        return self._write("complete", outputs, summary)

    def incomplete(self, outputs: Mapping[str, str], summary: Mapping[str, Any], reason: str) -> Manifest:
        """Write the ``incomplete`` manifest: the stage ran to its end but ``reason`` (one line) is undone.

        ``reason`` is stored as ``summary["incomplete"]``; :func:`require_stage` quotes it when
        a later stage is refused, and a resume (not :attr:`done`) runs the stage again.
        """
        return self._write("incomplete", outputs, {**summary, "incomplete": reason})
