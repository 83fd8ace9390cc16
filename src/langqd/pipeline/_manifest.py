"""``manifest.json``: what a stage directory holds, how it was made, and from which inputs.

Every stage writes one into its output directory, atomically: when it starts (``status:
"running"``) and when it ends (``"complete"``, with its outputs and a summary, or
``"incomplete"`` when it ran to its end but left items undone, e.g. trajectories the LLM
never described: the summary says how many and why, and ``--resume`` runs it again for them). The next
stage reads it to find the files it needs (``outputs``) and the directories further up the
chain (``inputs``), and a resumed stage compares it with its own settings: another stage,
configuration, seed or other input files are refused with a :class:`ConfigError`
(:class:`~langqd.pipeline.StageRun`, in ``_stage_run.py``, writes it and makes that check).
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from langqd import __version__
from langqd._core._io import read_versioned_json
from langqd.errors import ConfigError, FormatError

__all__ = [
    "MANIFEST_FILE",
    "MANIFEST_FORMAT",
    "Manifest",
    "find_upstream",
    "now_utc",
    "output_records",
    "read_manifest",
    "require_stage",
    "sha256_file",
    "verify_stage_files",
    "versions",
]

#: The manifest's file name inside every stage directory.
MANIFEST_FILE = "manifest.json"
#: The manifest's ``format`` field.
MANIFEST_FORMAT = "langqd.stage-manifest"
_VERSION = 1

Status = Literal["running", "complete", "incomplete"]
#: Every status a manifest may hold.
STATUSES: tuple[Status, ...] = ("running", "complete", "incomplete")


def now_utc() -> str:
    """The current UTC time as ISO 8601, to the second (the manifests' ``started`` and ``finished``)."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def sha256_file(path: str | os.PathLike[str]) -> str:
    """The SHA-256 hex digest of a file, read in 1 MiB blocks."""
    return str(_file_record(Path(path))["sha256"])


#: Line-oriented outputs: their manifest record also holds the number of complete lines.
_LINE_FILES = (".jsonl",)
#: Outputs a stage keeps appending to after it is complete (the human scores): never hashed.
_LIVE_OUTPUTS: Mapping[str, tuple[str, ...]] = {"score": ("scores.jsonl",)}


def _file_record(path: Path) -> dict[str, Any]:
    """``{"sha256", "bytes"}`` of a file, with ``"lines"`` (newline count) for a line-oriented file."""
    digest = hashlib.sha256()
    size = lines = 0
    last = b"\n"
    with open(path, "rb") as handle:
        while block := handle.read(1 << 20):
            digest.update(block)
            size += len(block)
            lines += block.count(b"\n")
            last = block[-1:]
    record: dict[str, Any] = {"sha256": digest.hexdigest(), "bytes": size}
    if path.suffix in _LINE_FILES:
        record["lines"] = lines
        record["torn"] = last != b"\n"
    return record


def output_records(folder: Path, stage: str, outputs: Mapping[str, str]) -> dict[str, dict[str, Any]]:
    """The record (:func:`_file_record`) of every file an output names (a folder: every file under it)."""
    live = set(_LIVE_OUTPUTS.get(stage, ()))
    records: dict[str, dict[str, Any]] = {}
    for name in outputs.values():
        path = folder / name
        targets = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for target in targets:
            relative = target.relative_to(folder).as_posix()
            if target.is_file() and relative not in live and relative != MANIFEST_FILE:
                record = _file_record(target)
                record.pop("torn", None)
                records[relative] = record
    return records


def _describe_record(record: Mapping[str, Any]) -> str:
    parts = []
    if "lines" in record:
        parts.append(f"{record['lines']} lines" + (" and a torn last line" if record.get("torn") else ""))
    parts.append(f"{record['bytes']} bytes, SHA-256 {str(record['sha256'])[:12]}...")
    return ", ".join(parts)


def verify_stage_files(manifest: Manifest, names: Sequence[str]) -> dict[str, str]:
    """Check the files ``names`` of a stage directory against its manifest; return their SHA-256.

    ``names`` are files or folders relative to ``manifest.directory`` (a folder: every file
    under it). Every stage that reads an upstream stage's files calls this (through
    :class:`StageInput`) before any work: a file that is missing, or whose content differs
    from what the producing stage recorded when it finished (its SHA-256, byte and line
    counts in the manifest's ``files``: a torn last line, an emptied or edited file) raises a
    :class:`~langqd.errors.FormatError` naming the file, what was recorded and what was found,
    and saying to re-run the producing stage. A manifest written before files were recorded is
    only checked for missing files. Returns ``{path relative to the directory: sha256}``.
    """
    folder = manifest.directory
    fix = f"re-run `langqd {manifest.stage}` into a new --out (or restore the file from a copy) and pass that directory"
    found: dict[str, str] = {}
    for name in names:
        path = folder / name
        prefix = f"{Path(name).as_posix()}/"
        recorded = [key for key in manifest.files if key == Path(name).as_posix() or key.startswith(prefix)]
        targets = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for key in recorded:
            if not (folder / key).is_file():
                raise FormatError(
                    f"input file {folder / key} is missing: the {manifest.stage} stage recorded it in "
                    f"{folder / MANIFEST_FILE} ({_describe_record(manifest.files[key])}); {fix}"
                )
        for target in targets:
            if not target.is_file():
                raise FormatError(f"input file {target} is missing; {fix}")
            key = target.relative_to(folder).as_posix()
            record = _file_record(target)
            expected = manifest.files.get(key)
            if expected is not None and (
                record["sha256"] != expected.get("sha256") or record["bytes"] != expected.get("bytes")
            ):
                raise FormatError(
                    f"input file {target} is not what the {manifest.stage} stage wrote: its manifest "
                    f"{folder / MANIFEST_FILE} records {_describe_record(expected)}, the file has "
                    f"{_describe_record(record)} (truncated or changed after the stage finished); {fix}"
                )
            found[key] = str(record["sha256"])
    return found


def versions() -> dict[str, str]:
    """langqd, Python, NumPy, torch (only when already imported: never imported for this) and the platform."""
    found = {
        "langqd": __version__,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "platform": platform.platform(),
    }
    torch = sys.modules.get("torch")
    if torch is not None:
        found["torch"] = str(getattr(torch, "__version__", "?"))
    return found


@dataclass(frozen=True, slots=True)
class Manifest:
    """The parsed ``manifest.json`` of a stage directory.

    * ``stage``: which stage wrote it; ``status``: ``"running"``, ``"complete"`` or
      ``"incomplete"`` (ran to its end with items undone; ``summary["incomplete"]`` says what);
    * ``config``: the stage configuration (``model_dump`` as JSON); ``seed``: the stage seed;
    * ``versions``: langqd, Python, NumPy, torch (when the stage used it) and the platform;
    * ``inputs``: ``{name: {"dir": path relative to this directory, "stage": ..., "files":
      {file relative to that directory: sha256}}}``;
    * ``outputs``: ``{key: file or folder relative to this directory}``, what the next stage reads;
    * ``files``: ``{file relative to this directory: {"sha256", "bytes", "lines" (``.jsonl``)}}``
      of every output file when the stage finished (empty while running, and in manifests of
      older versions); :func:`verify_stage_files` checks a later stage's inputs against it;
    * ``summary``: the stage's headline numbers (JSON);
    * ``started`` / ``finished``: ISO 8601 UTC times (``finished`` is None while running);
      ``elapsed_s``: wall seconds of the sessions that ran the stage (one that was killed is
      not counted);
    * ``directory``: where it was read from (not stored).
    """

    stage: str
    status: Status
    config: dict[str, Any]
    seed: int
    versions: dict[str, str]
    inputs: dict[str, dict[str, Any]]
    outputs: dict[str, str]
    summary: dict[str, Any]
    started: str
    finished: str | None
    elapsed_s: float
    directory: Path = field(compare=False)
    files: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        """Whether the stage finished with everything done."""
        return self.status == "complete"

    @property
    def incomplete(self) -> bool:
        """Whether the stage ran to its end but left items undone (``summary["incomplete"]`` says what)."""
        return self.status == "incomplete"

    def output(self, key: str) -> Path:
        """The absolute path of output ``key``; a :class:`FormatError` if the manifest has none."""
        if key not in self.outputs:
            raise FormatError(
                f"{self.directory / MANIFEST_FILE} lists no output {key!r} (it has {sorted(self.outputs)}); "
                "re-run the stage with this version of langqd"
            )
        return self.directory / self.outputs[key]

    def input_dir(self, name: str) -> Path:
        """The directory of input ``name`` (resolved against this directory)."""
        if name not in self.inputs:
            raise FormatError(
                f"{self.directory / MANIFEST_FILE} lists no input {name!r} (it has {sorted(self.inputs)})"
            )
        return (self.directory / str(self.inputs[name]["dir"])).resolve()

    def to_json(self) -> dict[str, Any]:
        """The JSON object written to ``manifest.json``."""
        return {
            "format": MANIFEST_FORMAT,
            "version": _VERSION,
            "stage": self.stage,
            "status": self.status,
            "config": self.config,
            "seed": self.seed,
            "versions": self.versions,
            "inputs": self.inputs,
            "outputs": self.outputs,
            "files": self.files,
            "summary": self.summary,
            "started": self.started,
            "finished": self.finished,
            "elapsed_s": self.elapsed_s,
        }


def read_manifest(directory: str | os.PathLike[str]) -> Manifest:
    """Read ``directory/manifest.json``; a missing, foreign or damaged file raises :class:`FormatError`."""
    folder = Path(directory)
    path = folder / MANIFEST_FILE
    if not path.is_file():
        raise FormatError(f"{folder} is not a langqd stage directory: it has no {MANIFEST_FILE}")
    data = read_versioned_json(path, kind=MANIFEST_FORMAT, versions=(_VERSION,), what="stage manifest")
    if data.get("status") not in STATUSES:
        raise FormatError(f"{path} has status {data.get('status')!r}, not one of {list(STATUSES)}; re-run the stage")
    try:
        return Manifest(
            stage=str(data["stage"]),
            status=data["status"],
            config=dict(data["config"]),
            seed=int(data["seed"]),
            versions=dict(data["versions"]),
            inputs=dict(data["inputs"]),
            outputs=dict(data["outputs"]),
            summary=dict(data["summary"]),
            started=str(data["started"]),
            finished=data["finished"],
            elapsed_s=float(data["elapsed_s"]),
            directory=folder,
            files={str(k): dict(v) for k, v in dict(data.get("files") or {}).items()},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"{path} lacks a field or has a bad value ({exc!r}); re-run the stage") from None


def require_stage(
    directory: str | os.PathLike[str], stage: str, *, what: str | None = None, allow_incomplete: bool = False
) -> Manifest:
    """The manifest of ``directory``, checked to be a **complete** ``stage`` directory (ConfigError otherwise).

    An ``"incomplete"`` stage (it ran to its end with items undone) is refused with a message
    saying what is missing and that ``--resume`` asks again for it, unless
    ``allow_incomplete`` (the caller then checks ``manifest.incomplete`` itself, e.g. the
    ``train`` stage with ``allow_incomplete = true``). A ``"running"`` one is always refused.
    """
    folder = Path(directory)
    label = what or f"the {stage} directory"
    if not folder.is_dir():
        raise ConfigError(f"{label} {folder} does not exist; run `langqd {stage}` first or fix the path")
    try:
        manifest = read_manifest(folder)
    except FormatError as exc:
        raise ConfigError(f"{label} {folder}: {exc}") from None
    if manifest.stage != stage:
        raise ConfigError(f"{folder} holds the output of stage {manifest.stage!r}, but {label} must be a {stage!r} one")
    if manifest.incomplete and not allow_incomplete:
        reason = manifest.summary.get("incomplete") or "items are missing"
        raise ConfigError(
            f"{folder} is an incomplete {stage} stage ({reason}); run `langqd {stage} ... --resume` with the "
            "same settings to ask again for what is missing"
        )
    if not manifest.complete and not manifest.incomplete:
        raise ConfigError(
            f"{folder} is an unfinished {stage} stage (status {manifest.status!r}); finish it with "
            f"`langqd {stage} ... --resume` first"
        )
    return manifest


def find_upstream(directory: str | os.PathLike[str], stage: str) -> Path:
    """The directory of ``stage`` that ``directory``'s stage was (indirectly) made from, via the manifests' inputs."""
    start = Path(directory).resolve()
    queue, seen = [start], set()
    while queue:
        folder = queue.pop(0)
        if folder in seen:
            continue
        seen.add(folder)
        manifest = read_manifest(folder)
        if manifest.stage == stage:
            return folder
        queue.extend(manifest.input_dir(name) for name in manifest.inputs)
    raise ConfigError(f"{directory} was not made from a {stage!r} stage (no {stage} directory up its inputs)")
