"""The shipped route reader: it loads, reads the waypoint the words name, and its written figures are its own."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from langqd.envs import paper_layout
from langqd.model import LoadedReader, pretrained_path, pretrained_reader
from langqd.plan import Landmark, Plan, route

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
RESULTS = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def reader() -> LoadedReader:
    return pretrained_reader("paper-maze")


def _place(name: str) -> np.ndarray:
    return np.asarray(route(Plan("", (), Landmark("object", name)), paper_layout()).points[-1])


def test_the_shipped_reader_loads_beside_the_policy(reader: LoadedReader) -> None:
    assert reader.model.config.world_size == 600.0 and reader.model.config.horizon == 400
    assert not reader.model.training
    assert reader.tokenizer.vocab_size_ <= reader.model.config.vocab_size
    from langqd.model import available_pretrained

    assert "paper-maze-reader" not in available_pretrained()  # a reader is no policy checkpoint


def test_the_reader_puts_the_waypoint_where_the_words_say(reader: LoadedReader) -> None:
    fridge = _place("fridge")
    stove, chair = _place("stove"), _place("chair")
    by_stove, by_chair = reader.read(
        ["pass the stove, then go to the fridge", "pass the chair, then go to the fridge"], np.array([fridge, fridge])
    )
    assert len(by_stove) >= 1 and len(by_chair) >= 1
    assert np.linalg.norm(by_stove.points[0] - stove) < 60 < np.linalg.norm(by_stove.points[0] - chair)
    assert np.linalg.norm(by_chair.points[0] - chair) < 60 < np.linalg.norm(by_chair.points[0] - stove)
    assert by_stove.steps[0] < 400 and by_chair.steps[0] < 400


def test_the_written_size_and_results_are_the_shipped_readers(reader: LoadedReader) -> None:
    params = sum(p.numel() for p in reader.model.parameters())
    assert f"{params:,}".replace(",", " ") + " parameters" in RESULTS
    size = (pretrained_path("paper-maze").parent / "paper-maze-reader" / "reader.safetensors").stat().st_size
    assert f"{size / 1e6:.2f} MB" in RESULTS
    cases = reader.extra["results"]["cases_900_with_target"]
    shipped, with_reader = cases["steering policy (shipped)"], cases["steering policy + route reader"]
    row = re.search(r"\| steering policy \+ route reader \| \*\*([\d.]+) %\*\* \| ([\d.]+) %", RESULTS)
    assert row is not None
    assert float(row.group(1)) == round(100 * with_reader["success_one"], 1)
    assert float(row.group(2)) == round(100 * with_reader["mean_all"], 2)
    assert f"| steering policy (shipped) | {100 * shipped['success_one']:.1f} %" in RESULTS
    words = reader.extra["results"]["words_route_pairs"]
    assert (
        f"| learned reader + steering (no planner) | {words['prompt_only_end']:.2f} | {words['route_lift']:.2f} |"
        in (RESULTS)
    )
