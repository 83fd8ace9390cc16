"""The train stage's optional route reader: fitted on the same training rows as the steering policy.

``[train] reader = true`` (steering policy only) adds ``reader/`` to the stage directory: a
:class:`~langqd.model.RouteReader` fitted by :class:`~langqd.model.training.RouteReaderTrainer`
on the training rows' descriptions and trajectories, with the stage's tokenizer, so that
``[deploy] reader = true`` reads each prompt's route with it. A resumed stage keeps a reader
that was already written.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from langqd.envs import MazeLayout
from langqd.llm import Description
from langqd.model import RouteReaderConfig, TextTokenizer, load_route_reader, save_route_reader
from langqd.model.training import RouteExamples, RouteReaderTrainConfig, RouteReaderTrainer
from langqd.qd import Repertoire

__all__ = ["READER_DIR", "train_reader"]

#: The reader's folder inside a train stage directory.
READER_DIR = "reader"


def train_reader(
    folder: Path,
    rep: Repertoire,
    texts: list[Description],
    tokenizer: TextTokenizer,
    layout: MazeLayout,
    train_rows: np.ndarray,
    *,
    steps: int,
    width: int,
    seed: int,
    progress: bool,
) -> dict[str, Any]:
    """Fit (or keep, when already written) the route reader of the training rows; its summary."""
    out = folder / READER_DIR
    if (out / "reader.json").is_file():
        extra = load_route_reader(out).extra
        return {"reader": dict(extra.get("final", {}))}
    examples = RouteExamples.build(
        rep, texts, tokenizer, layout=layout, rows=np.asarray(train_rows), max_text=tokenizer.max_length
    )
    config = RouteReaderConfig(
        vocab_size=tokenizer.vocab_size_,
        max_text=tokenizer.max_length,
        d_model=width,
        world_size=layout.world_size,
        horizon=rep.steps,
    )
    trainer = RouteReaderTrainer(RouteReaderTrainConfig(max_steps=steps, seed=seed))
    result = trainer.fit(examples, config, progress=progress)
    history = [_finite(row) for row in result.history]
    final = {k: v for k, v in _finite(result.final).items() if k != "lr"}
    save_route_reader(
        out,
        result.reader,
        tokenizer,
        extra={
            "examples": len(examples),
            "trainer": trainer.config.model_dump(mode="json"),
            "history": history,
            "final": final,
        },
    )
    return {"reader": final}


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    """An evaluation with its NaN / infinite numbers as None (no waypoint held out): standard JSON."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}
