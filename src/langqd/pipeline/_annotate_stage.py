"""Stage ``annotate``: the semantic annotation (SPEC section 4) of every trajectory of a repertoire."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import ClassVar

from langqd._core._io import atomic_write_text
from langqd._core._jsonl import read_jsonl
from langqd.annotate import Annotation, Annotator, AnnotatorConfig, event_program
from langqd.errors import FormatError
from langqd.pipeline._manifest import require_stage
from langqd.pipeline._stage_config import StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._world import repertoire_files, run_world
from langqd.qd import Repertoire

__all__ = ["AnnotateStageConfig", "read_annotations", "run_annotate", "write_annotations"]


class AnnotateStageConfig(StageConfig, AnnotatorConfig):
    """Settings of the ``annotate`` stage: the :class:`~langqd.annotate.AnnotatorConfig` fields (SPEC section 4).

    Sampling every ``every`` steps (40) plus the last one, objects within ``radius`` (30)
    annotation units, axis tolerance ``align_tol`` (6). The presets are the defaults.
    """

    stage: ClassVar[str] = "annotate"

    def annotator(self) -> AnnotatorConfig:
        """The :class:`~langqd.annotate.AnnotatorConfig` of these settings."""
        return AnnotatorConfig(**{name: getattr(self, name) for name in AnnotatorConfig.model_fields})


def load_repertoire(directory: Path) -> Repertoire:
    """The repertoire of a complete ``repertoire`` stage directory."""
    return Repertoire.load(require_stage(directory, "repertoire").output("repertoire"))


def read_annotations(path: str | os.PathLike[str]) -> list[Annotation]:
    """The annotations of an ``annotations.jsonl`` file (or of the ``annotate`` stage directory holding it)."""
    source = Path(path)
    if source.is_dir():
        source = require_stage(source, "annotate").output("annotations")
    if not source.is_file():
        raise FormatError(f"annotations file not found: {source}")
    annotations: list[Annotation] = []
    for number, record in enumerate(read_jsonl(source, what="annotations file")):
        try:
            annotations.append(Annotation.from_dict(record))
        except FormatError as exc:
            raise FormatError(f"annotations file {source}, line {_line_of(source, number)}: {exc}") from exc
    return annotations


def _line_of(source: Path, index: int) -> int:
    """The line number of the ``index``-th record (0-based) of a JSONL file, blank lines skipped as the reader does."""
    seen = -1
    with open(source, "rb") as handle:
        for number, raw in enumerate(handle, start=1):
            if raw.strip():
                seen += 1
                if seen == index:
                    return number
    return index + 1


def run_annotate(
    config: AnnotateStageConfig,
    repertoire: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Annotate every trajectory of the ``repertoire`` stage directory into ``out``; return ``out``.

    Writes ``annotations.jsonl`` (one :meth:`~langqd.annotate.Annotation.to_dict` envelope per
    line, in repertoire row order) and ``manifest.json``. The stage has no randomness; ``seed``
    is only recorded. The objects and tiles are those of the layout the repertoire stage
    recorded (:func:`~langqd.pipeline.run_world`). ``progress`` is accepted for uniformity (the
    stage takes about a second for 16 000 trajectories).
    """
    source = Path(repertoire)
    require_stage(source, "repertoire", what="the repertoire input")
    stage = StageRun.prepare(
        "annotate",
        config,
        out=out,
        seed=seed,
        resume=resume,
        inputs={"repertoire": StageInput(source, repertoire_files(source))},
    )
    if stage.done:
        return stage.out
    stage.start()
    rep = load_repertoire(source)
    layout = run_world(source).layout  # the layout the repertoire recorded
    annotations = Annotator(config.annotator(), layout=layout).annotate_many(rep)
    write_annotations(stage.out / "annotations.jsonl", annotations)
    programs = [event_program(a) for a in annotations]
    idle = sum(1 for p in programs if p.idle)
    objects = sorted({o for p in programs for o in p.objects})
    summary = {
        "annotations": len(annotations),
        "points_per_annotation": len(annotations[0]) if annotations else 0,
        "idle": idle,
        "objects_visited": objects,
        "layout": layout.name,
    }
    stage.complete({"annotations": "annotations.jsonl"}, summary)
    return stage.out


def write_annotations(path: Path, annotations: Iterable[Annotation]) -> None:
    """Write ``annotations`` to ``path`` atomically: one compact, key-sorted JSON envelope per line."""
    text = "".join(
        json.dumps(a.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n" for a in annotations
    )
    atomic_write_text(path, text)
