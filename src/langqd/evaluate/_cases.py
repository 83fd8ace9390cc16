"""Evaluation test cases: a prompt and a target behaviour descriptor, optionally with the reference trajectory.

The paper's test set is 900 (prompt, target BD) pairs taken from held-out trajectories of
the repertoire: the description the LLM wrote for a trajectory is the prompt and the
trajectory's final position is the target. :func:`cases_from_split` builds exactly that
from a repertoire, its descriptions and the held-out rows; :func:`save_cases` /
:func:`load_cases` keep a test set in a small JSON Lines file so that it can be shared,
edited by hand or written by other tools.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from langqd._core._io import atomic_write_text
from langqd._core._types import FloatArray, IntArray
from langqd._core._validate import is_number
from langqd.envs import SemanticLayout, Trajectory, layout_or_paper
from langqd.errors import FormatError, InputError
from langqd.llm.offline import DESCRIPTOR
from langqd.qd import Repertoire

__all__ = ["EvalCase", "cases_from_split", "load_cases", "save_cases"]

_FIELDS = ("case_id", "prompt", "target_bd", "style")


@dataclass(frozen=True, slots=True, eq=False)
class EvalCase:
    """One test case: steer the policy with ``prompt`` (towards the world-frame ``target_bd``, if given).

    * ``prompt``: the text instruction (non-empty);
    * ``target_bd``: the (2,) target final position in the **world frame** (read-only float64),
      or None for a prompt-only case: :func:`~langqd.evaluate.deploy` then grounds the prompt
      with a planner (:mod:`langqd.plan`) and records the plan's end point as the target;
    * ``case_id``: a non-empty identifier, unique within a test set (reports and judgements
      refer to cases by it);
    * ``style``: the description style the prompt was written in (``"request"``,
      ``"instruction"``, ``"narrative"``), or None when unknown; reports break results down by it;
    * ``reference``: the trajectory the prompt was written for, when known (judges may compare
      against it). It is never stored in the JSONL files of :func:`save_cases`.

    Whether the target lies inside a given maze is checked by :func:`load_cases` and by
    :func:`~langqd.evaluate.deploy`, which know the layout.
    """

    prompt: str
    target_bd: FloatArray | None
    case_id: str
    style: str | None = None
    reference: Trajectory | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.prompt, str) or not self.prompt.strip():
            raise InputError(
                f"case {self.case_id!r}: the prompt must be a non-empty string, got {self.prompt!r}; "
                "give the text instruction the policy should follow"
            )
        if not isinstance(self.case_id, str) or not self.case_id.strip():
            raise InputError(f"case_id must be a non-empty string, got {self.case_id!r}")
        self._check_extras()
        if self.target_bd is None:
            return
        try:
            bd = np.array(self.target_bd, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as err:
            raise InputError(
                f"case {self.case_id!r}: target_bd must be two numbers [x, y], got {self.target_bd!r}"
            ) from err
        if bd.shape != (2,) or not np.all(np.isfinite(bd)):
            raise InputError(
                f"case {self.case_id!r}: target_bd must be two finite numbers [x, y] (world frame), "
                f"got {np.asarray(self.target_bd).tolist()!r}"
            )
        bd.setflags(write=False)
        object.__setattr__(self, "target_bd", bd)

    def _check_extras(self) -> None:
        if self.style is not None and (not isinstance(self.style, str) or not self.style):
            raise InputError(f"case {self.case_id!r}: style must be a non-empty string or None, got {self.style!r}")
        if self.reference is not None and not isinstance(self.reference, Trajectory):
            raise InputError(
                f"case {self.case_id!r}: reference must be a langqd.envs.Trajectory or None, "
                f"got {type(self.reference).__name__}"
            )

    @property
    def target(self) -> FloatArray:
        """The (2,) world-frame target; :class:`InputError` for a prompt-only case (deploy it to get one)."""
        if self.target_bd is None:
            raise InputError(
                f"case {self.case_id!r} has no target: deploy() plans prompt-only cases and records the plan's end"
            )
        return self.target_bd

    def to_json_dict(self) -> dict[str, Any]:
        """The JSONL record of this case: ``case_id``, ``prompt``, ``target_bd`` [x, y] and ``style``."""
        return {
            "case_id": self.case_id,
            "prompt": self.prompt,
            "target_bd": None if self.target_bd is None else [float(v) for v in self.target_bd],
            "style": self.style,
        }

    def __repr__(self) -> str:
        target = "None" if self.target_bd is None else f"({self.target_bd[0]:.1f}, {self.target_bd[1]:.1f})"
        text = self.prompt if len(self.prompt) <= 40 else self.prompt[:37] + "..."
        return f"EvalCase(case_id={self.case_id!r}, target_bd={target}, style={self.style!r}, prompt={text!r})"


class _DescriptionLike(Protocol):
    """What :func:`cases_from_split` reads of a description (``langqd.llm.Description`` conforms)."""

    @property
    def trajectory_index(self) -> int: ...

    @property
    def text(self) -> str: ...

    @property
    def style(self) -> str: ...


def check_cases_in_world(cases: Sequence[EvalCase], layout: SemanticLayout) -> None:
    """Raise :class:`InputError` naming the first case whose target BD lies outside ``layout``'s world."""
    low, high = (np.asarray(b, dtype=np.float64) for b in layout.bd_bounds)
    for case in cases:
        if case.target_bd is None:
            continue
        if np.any(case.target_bd < low) or np.any(case.target_bd > high):
            raise InputError(
                f"case {case.case_id!r}: target_bd {case.target_bd.tolist()} lies outside the world of maze "
                f"{layout.name!r} ({low.tolist()} to {high.tolist()}); targets are world-frame (x, y) "
                "positions (convert annotation-frame points with layout.from_annotation_frame)"
            )


def check_unique_ids(cases: Iterable[EvalCase]) -> None:
    """Raise :class:`InputError` if two cases share a ``case_id``."""
    seen: set[str] = set()
    for case in cases:
        if case.case_id in seen:
            raise InputError(f"case_id {case.case_id!r} appears twice; every case of a test set needs its own id")
        seen.add(case.case_id)


def cases_from_split(
    repertoire: Repertoire,
    descriptions: Sequence[_DescriptionLike],
    rows: IntArray | Sequence[int],
    *,
    missing: str = "skip",
) -> tuple[EvalCase, ...]:
    """The test cases of the held-out ``rows`` of ``repertoire``: each row's description and final position.

    ``descriptions`` are records with ``trajectory_index`` (a repertoire row), ``text`` and
    ``style``, e.g. :func:`langqd.llm.read_descriptions`' output. For every row (in the given
    order) each of its descriptions becomes one case whose prompt is the text, whose target is
    the row's final world position and whose ``reference`` is the row's trajectory. Case ids
    are the row number (``"17"``), with ``":k"`` appended for the k-th extra description of a
    row (``"17:1"``). Rows without a description are skipped (``missing="skip"``, e.g. rows
    the describer failed on) or raise (``missing="error"``). The test rows typically come from
    :func:`langqd.qd.split_rows`.
    """
    if missing not in ("skip", "error"):
        raise InputError(f"missing must be 'skip' or 'error', got {missing!r}")
    idx = np.asarray(rows)
    if idx.size == 0:
        raise InputError("rows is empty: pass the held-out repertoire rows (e.g. split_rows(...)[2])")
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise InputError(f"rows must be a 1-d sequence of ints, got dtype {idx.dtype} and shape {idx.shape}")
    n = len(repertoire)
    if idx.min() < 0 or idx.max() >= n:
        raise InputError(
            f"rows must lie in [0, {n}) for a repertoire of {n} trajectories, got {idx.min()}..{idx.max()}"
        )
    by_row: dict[int, list[_DescriptionLike]] = {}
    for description in descriptions:
        by_row.setdefault(int(description.trajectory_index), []).append(description)
    trajectories = repertoire.trajectories()
    cases: list[EvalCase] = []
    for row in (int(r) for r in idx):
        found = by_row.get(row, [])
        if not found and missing == "error":
            raise InputError(
                f"repertoire row {row} has no description; describe it first or pass missing='skip' to leave it out"
            )
        reference = trajectories[row]
        for k, description in enumerate(found):
            cases.append(
                EvalCase(
                    prompt=description.text,
                    target_bd=reference.bd,
                    case_id=str(row) if k == 0 else f"{row}:{k}",
                    style=description.style,
                    reference=reference,
                )
            )
    if not cases:
        raise InputError("none of the rows has a description: check that the descriptions index this repertoire")
    check_unique_ids(cases)
    return tuple(cases)


def save_cases(cases: Sequence[EvalCase], path: str | os.PathLike[str]) -> Path:
    """Write ``cases`` to a JSON Lines file atomically, one case per line; returns the path.

    Each line is ``{"case_id": ..., "prompt": ..., "target_bd": [x, y], "style": ...}`` (the
    target in the world frame; ``null`` for a prompt-only case). Reference trajectories are
    **not** stored: a loaded test set has ``reference=None`` (keep the repertoire and rebuild
    with :func:`cases_from_split` when a judge needs them).
    """
    items = list(cases)
    if not items or not all(isinstance(c, EvalCase) for c in items):
        raise InputError("save_cases needs a non-empty sequence of EvalCase records")
    check_unique_ids(items)
    text = "".join(
        json.dumps(c.to_json_dict(), ensure_ascii=False, sort_keys=True, allow_nan=False) + "\n" for c in items
    )
    return atomic_write_text(path, text)


def _case_from_record(record: Any, where: str) -> EvalCase:
    """One :class:`EvalCase` from a parsed JSONL line, errors prefixed with ``where`` (file:line)."""
    if not isinstance(record, dict):
        raise FormatError(f"{where}: expected a JSON object with {list(_FIELDS)}, got {type(record).__name__}")
    absent = [k for k in ("prompt", "target_bd") if k not in record]
    if absent:
        raise FormatError(f"{where}: missing field(s) {absent}; every line needs at least 'prompt' and 'target_bd'")
    unknown = sorted(set(record) - set(_FIELDS))
    if unknown:
        raise FormatError(f"{where}: unknown field(s) {unknown}; allowed fields are {list(_FIELDS)}")
    bd = record["target_bd"]
    if bd is not None and (
        not isinstance(bd, list) or len(bd) != 2 or not all(is_number(v) and math.isfinite(v) for v in bd)
    ):
        raise FormatError(f"{where}: target_bd must be null or a list of two finite numbers [x, y], got {bd!r}")
    case_id = record.get("case_id")
    style = record.get("style")
    if case_id is not None and not isinstance(case_id, str):
        raise FormatError(f"{where}: case_id must be a string, got {case_id!r}")
    if style is not None and not isinstance(style, str):
        raise FormatError(f"{where}: style must be a string or null, got {style!r}")
    try:
        target = None if bd is None else np.asarray(bd, dtype=np.float64)
        return EvalCase(prompt=record["prompt"], target_bd=target, case_id=case_id or "", style=style)
    except InputError as err:
        raise FormatError(f"{where}: {err}") from err


def load_cases(path: str | os.PathLike[str], *, layout: SemanticLayout | None = None) -> tuple[EvalCase, ...]:
    """Read a test set written by :func:`save_cases` (or by hand), validating every line.

    Blank lines are ignored; a line without ``case_id`` gets its line number as id. Raises
    :class:`~langqd.errors.FormatError` naming the file and line for malformed JSON, missing or
    unknown fields, an empty prompt, a target that is not two finite numbers, a duplicate id,
    or a target outside the world of ``layout`` (default: the paper's maze). Loaded cases have
    no reference trajectory.
    """
    source = Path(path)
    if not source.is_file():
        raise FormatError(f"test-case file not found: {source}")
    try:
        lines = source.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise FormatError(f"{source} is not UTF-8 text: {err}") from err
    maze = layout_or_paper(layout)
    cases: list[EvalCase] = []
    seen: dict[str, int] = {}
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{source}:{number}"
        try:
            record = json.loads(line)
        except json.JSONDecodeError as err:
            raise FormatError(f"{where}: not valid JSON ({err.msg}); each line must be one JSON object") from err
        if isinstance(record, dict) and "case_id" not in record:
            record = {**record, "case_id": str(number)}
        case = _case_from_record(record, where)
        if case.case_id in seen:
            raise FormatError(
                f"{where}: case_id {case.case_id!r} was already used on line {seen[case.case_id]}; ids must be unique"
            )
        seen[case.case_id] = number
        try:
            check_cases_in_world([case], maze)
        except InputError as err:
            raise FormatError(f"{where}: {err}") from err
        cases.append(case)
    if not cases:
        raise FormatError(f"{source} holds no test cases; write one JSON object per line (see save_cases)")
    return tuple(cases)


def readable_prompt(text: str, target: Sequence[float] | None = None) -> str:
    """``text`` with the describers' ``<DESCRIPTOR>`` placeholder written out for a reader.

    It becomes "the target (x, y)" with ``target`` (world frame, rounded to whole units), else
    "the target": a report shows what the placeholder stands for, never the raw token.
    """
    if DESCRIPTOR not in text:
        return text
    where = "the target" if target is None else f"the target ({float(target[0]):.0f}, {float(target[1]):.0f})"
    return text.replace(DESCRIPTOR, where)
