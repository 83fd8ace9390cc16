"""An LLM judge: our prompt of SPEC section 7, structured output where supported, a robust score parser.

The judge sends one chat request per prompt/trajectory pair. The system message gives the
annotation frame, the tile layout and the table of objects (name, position, tile); the user
message gives the prompt and the trajectory's annotated points, asks the seven questions
(what was asked, what was reached, the final destination expected and reached, the
distance between them, the objects and colours asked for and visited, the extra ones, the
missed ones), then for the reasoning and the score, written ``score==<value>``.

With ``structured=True`` (the default) the request also carries a JSON schema
(``{"reasoning": str, "score": number}``), which OpenAI-compatible servers and Ollama
enforce; answers are read as JSON first and with :func:`~langqd.evaluate.parse_score`
otherwise, so a server that ignores the schema still works. An answer without a readable
score is asked again **once** (the answer and a short reminder are sent back); if the second
answer has no score either, the judgement is *missing* (``parsed=False``, ``score=nan``,
the answers in ``details``), never 0.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, Literal, get_args

import numpy as np

from langqd._core._validate import check_int
from langqd.annotate import Annotation, event_program
from langqd.envs import SemanticLayout, Trajectory, layout_or_paper
from langqd.errors import ConfigError, InputError
from langqd.evaluate._judgement import Judgement
from langqd.evaluate._score_parse import parse_score, read_score_value
from langqd.llm import ChatMessage, Completion, CompletionRequest, LLMBackend, LLMError, complete_many

__all__ = ["JUDGE_PROMPT_VERSION", "JUDGE_RESPONSE_SCHEMA", "PROMPT_VARIANTS", "LLMJudge", "PromptVariant"]

#: The prompt wordings: ``"default"`` (the seven questions answered one by one, then the
#: reasoning) and ``"concise"`` (the same facts and questions, answered in a few sentences).
PromptVariant = Literal["default", "concise"]
#: The prompt variants, in order.
PROMPT_VARIANTS: tuple[PromptVariant, ...] = get_args(PromptVariant)
#: Bumped whenever the judge prompt's wording changes (the text is part of every request, so of cache keys).
JUDGE_PROMPT_VERSION = 1
#: The structured-output schema of a judge answer.
JUDGE_RESPONSE_SCHEMA: Mapping[str, Any] = {
    "type": "object",
    "properties": {"reasoning": {"type": "string"}, "score": {"type": "number"}},
    "required": ["reasoning", "score"],
    "additionalProperties": False,
}

_SYSTEM = """\
You judge whether a small wheeled robot did what a user asked it to do in a maze.

The maze is a {size} x {size} square seen from above. Positions are [x, y] with x growing towards \
the east (right) and y growing towards the north (up); the origin [0, 0] is the south-west corner. \
The floor is covered with {rows} x {cols} coloured tiles of equal size; from the northern row to the \
southern row, each row listed from west to east:
{tiles}

The objects in the maze (the robot can drive over them; they are landmarks, not obstacles):
| object | position [x, y] | tile |
|---|---|---|
{objects}

You receive the user's prompt and the path the robot followed, as a JSON list of points in time \
order. In every point, "timestep" says when the robot was there, "pos" is its [x, y] position, \
{semantics}, \
and "colors" is the colour of the tile under the robot. The prompt may say <DESCRIPTOR> instead of \
its final place: then any final place is acceptable."""

#: How the system message explains "semantics": with an example object (the layout's last), or for a maze without.
_SEMANTICS = (
    '"semantics" lists the objects near the robot and where the robot is relative to each one '
    '("north west of {example}": the robot is to the north-west of the {example}; "on {example}": it is at the '
    "{example})"
)
_SEMANTICS_WITHOUT_OBJECTS = '"semantics" lists the objects near the robot (always empty here: the maze has no objects)'

_QUESTIONS = """\
1. What does the prompt ask for: which places, in which order, and where should the robot end?
2. What did the robot actually do: which places did it reach, in which order?
3. Which final destination does the prompt expect, and where did the robot end?
4. How far is the robot's final position from that destination (on it, close, far)?
5. Which objects and tile colours does the prompt ask for, and which of them did the robot visit?
6. Which places did the robot visit that the prompt does not ask for (extra places)?
7. Which places asked for did the robot miss?"""

_TASK = {
    "default": (
        "Answer the seven questions one by one, then reason about how well the path follows the prompt: "
        "the order of the places and the final destination matter most, extra places matter little."
    ),
    "concise": (
        "Think about the seven questions and answer them in at most four short sentences: the order of the "
        "places and the final destination matter most, extra places matter little."
    ),
}

_SCORE_RULE = (
    "The score is a number from 0 to 1 in steps of 0.1: 1 when the robot does exactly what the prompt asks, "
    "0 when the path has nothing to do with it."
)
# no worked example with a number: an answer that echoes the instructions must not yield a score
_TEXT_FORMAT = (
    "End your answer with the score on its own line, written exactly as score==<value> where <value> is one of "
    "0.0, 0.1, ..., 1.0."
)
_JSON_FORMAT = (
    'Answer with a JSON object with two keys: "reasoning" (your answers and reasoning, as text) and "score" '
    "(the score, a number)."
)
_REASK_TEXT = (
    "Your answer has no readable score. Reply with one line only: score==<value>, where <value> is a number "
    "from 0 to 1 in steps of 0.1."
)
_REASK_JSON = (
    'Your answer has no readable score. Reply with the JSON object {"reasoning": "...", "score": <value>} '
    "only, where <value> is a number from 0 to 1 in steps of 0.1."
)
_FENCE = re.compile(r"^\s*```(?:json)?\s*(.*?)\s*```\s*$", re.DOTALL | re.IGNORECASE)


def _read_answer(text: str) -> tuple[float | None, str, str | None]:
    """(score or None, reasoning, how it was read: "json", "score==" or None)."""
    body = text.strip()
    fenced = _FENCE.match(body)
    if fenced is not None:
        body = fenced.group(1)
    reasoning = text
    start, end = body.find("{"), body.rfind("}")
    if start != -1 and end > start:
        try:
            data = json.loads(body[start : end + 1])
        except ValueError:
            data = None
        if isinstance(data, Mapping):
            given = data.get("reasoning")
            reasoning = given if isinstance(given, str) else text
            value = read_score_value(data.get("score"))
            if value is None:
                value = parse_score(reasoning)
            if value is not None:
                return value, reasoning, "json"
    value = parse_score(text)
    return value, reasoning, ("score==" if value is not None else None)


class LLMJudge:
    """A judge that asks an LLM (any :class:`~langqd.llm.LLMBackend`) with our SPEC section 7 prompt.

    * ``backend``: the model; wrap it in :class:`~langqd.llm.CachedBackend` to never send a
      request twice.
    * ``layout``: the maze whose frame, tiles and objects the prompt describes (default: the
      paper's maze).
    * ``prompt_variant``: one of :data:`PROMPT_VARIANTS`.
    * ``temperature``, ``seed``, ``max_tokens``: sent with every request (temperature 0 and a
      fixed seed make the judge as repeatable as the server allows).
    * ``structured``: send :data:`JUDGE_RESPONSE_SCHEMA` as the request's ``response_schema``
      and ask for JSON; with False, ask for ``score==<value>`` at the end of free text.
    * ``reask``: ask once more when an answer has no readable score (never more than once).

    ``judge`` propagates the backend's :class:`~langqd.llm.LLMError` (a transport or server
    failure is not a missing score); :meth:`judge_many` can turn them into missing
    judgements instead. The reference trajectory is not used. ``details`` holds the raw
    answers, how the score was read (``"json"`` or ``"score=="``), the number of requests
    and the model name. Requests carry ``context={"task": "judge", ...}`` (the prompt, the
    annotation and its event program) for offline backends.
    """

    def __init__(
        self,
        backend: LLMBackend,
        layout: SemanticLayout | None = None,
        *,
        prompt_variant: PromptVariant = "default",
        temperature: float = 0.0,
        seed: int = 0,
        max_tokens: int = 1024,
        structured: bool = True,
        reask: bool = True,
    ) -> None:
        if not isinstance(backend, LLMBackend):
            raise ConfigError(
                f"backend must be a langqd.llm.LLMBackend (a `name` and a `complete(request)`), "
                f"got {type(backend).__name__}"
            )
        if prompt_variant not in PROMPT_VARIANTS:
            raise ConfigError(f"prompt_variant must be one of {list(PROMPT_VARIANTS)}, got {prompt_variant!r}")
        if (
            isinstance(temperature, bool)
            or not isinstance(temperature, (int, float))
            or not math.isfinite(temperature)
            or temperature < 0
        ):
            raise ConfigError(f"temperature must be a number >= 0, got {temperature!r}")
        check_int(seed, "seed")
        check_int(max_tokens, "max_tokens", minimum=16)
        if not isinstance(structured, bool) or not isinstance(reask, bool):
            raise ConfigError("structured and reask must be bools")
        self.backend = backend
        self.layout = layout_or_paper(layout)
        if not isinstance(self.layout, SemanticLayout):
            raise ConfigError(f"layout must be a langqd.envs.SemanticLayout, got {type(layout).__name__}")
        self.prompt_variant: PromptVariant = prompt_variant
        self.temperature = float(temperature)
        self.seed = seed
        self.max_tokens = max_tokens
        self.structured = structured
        self.reask = reask
        self._system = self._system_message()

    @property
    def name(self) -> str:
        """``"llm:<backend name>:<prompt variant>"``."""
        return f"llm:{self.backend.name}:{self.prompt_variant}"

    def __repr__(self) -> str:
        return (
            f"LLMJudge(backend={self.backend.name!r}, variant={self.prompt_variant!r}, "
            f"temperature={self.temperature:g}, seed={self.seed}, structured={self.structured})"
        )

    # -- prompts --------------------------------------------------------------------------
    def _system_message(self) -> str:
        layout = self.layout
        rows = layout.tiles.colors
        tiles = "\n".join(" | ".join(row) for row in rows)
        objects = []
        for obj in layout.objects:
            x, y = (round(float(v), 6) for v in layout.to_annotation_frame(np.asarray(obj.position, dtype=np.float64)))
            also = f" (also called {' or '.join(obj.aliases)})" if obj.aliases else ""
            objects.append(f"| {obj.name}{also} | [{x:g}, {y:g}] | {layout.tile_at(obj.position)} |")
        return _SYSTEM.format(
            size=f"{layout.annotation_size:g}",
            rows=len(rows),
            cols=len(rows[0]),
            tiles=tiles,
            objects="\n".join(objects) if objects else "| (none) | | |",
            # the example is one of this maze's own objects (the last: the paper's sofa), never another maze's
            semantics=_SEMANTICS.format(example=layout.objects[-1].name) if objects else _SEMANTICS_WITHOUT_OBJECTS,
        )

    @property
    def system_prompt(self) -> str:
        """The system message every request starts with (frame, tiles, object table)."""
        return self._system

    def user_message(self, prompt: str, annotation: Annotation) -> str:
        """The user message for one pair: the prompt, the path, the seven questions and the answer format."""
        fmt = _JSON_FORMAT + " " + _TEXT_FORMAT.replace("End your answer with", "Also end the reasoning with")
        return (
            f"The user's prompt:\n{prompt.strip() or '(empty)'}\n\n"
            f"The path of the robot:\n{annotation.to_json_str()}\n\n"
            f"{_QUESTIONS}\n\n{_TASK[self.prompt_variant]} {_SCORE_RULE}\n"
            f"{fmt if self.structured else _TEXT_FORMAT}"
        )

    def request(self, prompt: str, annotation: Annotation) -> CompletionRequest:
        """The first request for one pair (what :meth:`judge` sends)."""
        if not isinstance(prompt, str):
            raise InputError(f"a prompt must be a str, got {type(prompt).__name__}")
        if not isinstance(annotation, Annotation):
            raise InputError(f"judge() takes an Annotation, got {type(annotation).__name__}")
        context = {
            "task": "judge",
            "judge_prompt_version": JUDGE_PROMPT_VERSION,
            "variant": self.prompt_variant,
            "prompt": prompt,
            "annotation": annotation.to_json(),
            "events": event_program(annotation).to_json(),
        }
        return CompletionRequest(
            (ChatMessage("system", self._system), ChatMessage("user", self.user_message(prompt, annotation))),
            temperature=self.temperature,
            max_tokens=self.max_tokens,
            seed=self.seed,
            response_schema=JUDGE_RESPONSE_SCHEMA if self.structured else None,
            context=context,
        )

    def _reask_request(self, first: CompletionRequest, answer: str) -> CompletionRequest:
        reminder = _REASK_JSON if self.structured else _REASK_TEXT
        return CompletionRequest(
            (*first.messages, ChatMessage("assistant", answer), ChatMessage("user", reminder)),
            temperature=first.temperature,
            max_tokens=first.max_tokens,
            seed=first.seed,
            response_schema=first.response_schema,
            context={**dict(first.context or {}), "reask": True},
        )

    # -- judging --------------------------------------------------------------------------
    def _verdict(self, answers: Sequence[Completion]) -> Judgement:
        details: dict[str, Any] = {
            "answers": [c.text for c in answers],
            "requests": len(answers),
            "model": answers[-1].model,
            "structured": self.structured,
            "prompt_variant": self.prompt_variant,
        }
        for completion in reversed(answers):
            score, reasoning, source = _read_answer(completion.text)
            if score is not None:
                details["read_as"] = source
                if completion is not answers[0]:
                    first = _read_answer(answers[0].text)[1]
                    reasoning = first if first.strip() else reasoning
                return Judgement(score, reasoning, self.name, True, details)
        return Judgement.missing(
            self.name,
            f"no readable score in {len(answers)} answer(s) of {answers[-1].model!r}; counted as missing",
            details,
        )

    def _needs_reask(self, completion: Completion) -> bool:
        return self.reask and _read_answer(completion.text)[0] is None

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        """Ask the LLM once (twice when the first answer has no score) and read its score."""
        first = self.request(prompt, annotation)
        answer = self.backend.complete(first)
        answers = [answer]
        if self._needs_reask(answer):
            answers.append(self.backend.complete(self._reask_request(first, answer.text)))
        return self._verdict(answers)

    def judge_many(
        self,
        prompts: Sequence[str],
        annotations: Sequence[Annotation],
        *,
        concurrency: int = 8,
        progress: bool = False,
        on_error: Literal["raise", "missing"] = "raise",
    ) -> list[Judgement]:
        """:meth:`judge` for many pairs, ``concurrency`` requests at a time, results in input order.

        Uses :func:`~langqd.llm.complete_many` (one pass, then one re-ask pass for the
        answers without a score). A request that failed with an ``LLMError`` raises it
        (``on_error="raise"``) or gives a missing judgement with the error in ``details``
        (``on_error="missing"``).
        """
        if len(prompts) != len(annotations):
            raise InputError(
                f"got {len(prompts)} prompts but {len(annotations)} annotations; give one of each per pair"
            )
        if on_error not in ("raise", "missing"):
            raise ConfigError(f"on_error must be 'raise' or 'missing', got {on_error!r}")
        requests = [self.request(p, a) for p, a in zip(prompts, annotations, strict=True)]
        firsts = complete_many(self.backend, requests, concurrency=concurrency, progress=progress, desc="judge")
        answers: list[list[Completion] | LLMError] = [[r] if isinstance(r, Completion) else r for r in firsts]
        redo = [(i, a) for i, a in enumerate(answers) if isinstance(a, list) and self._needs_reask(a[0])]
        if redo:
            again = [self._reask_request(requests[i], slot[0].text) for i, slot in redo]
            seconds = complete_many(self.backend, again, concurrency=concurrency, progress=progress, desc="re-ask")
            for (i, slot), result in zip(redo, seconds, strict=True):
                if isinstance(result, LLMError):
                    answers[i] = result
                else:
                    slot.append(result)
        out: list[Judgement] = []
        for entry in answers:
            if isinstance(entry, LLMError):
                if on_error == "raise":
                    raise entry
                out.append(
                    Judgement.missing(
                        self.name,
                        f"the LLM request failed: {type(entry).__name__}: {entry.message}",
                        {"llm_error": type(entry).__name__, "message": entry.message},
                    )
                )
            else:
                out.append(self._verdict(entry))
        return out
