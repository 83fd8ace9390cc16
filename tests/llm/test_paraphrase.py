"""The paraphrase pass: accepted only when valid and in the same place order, else the original stays."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pytest

from langqd._core._jsonl import read_jsonl
from langqd.envs import paper_layout
from langqd.llm import Completion, CompletionRequest, TemplateBackend, Validator, describe, paraphrase
from langqd.llm._paraphrase import same_order
from langqd.llm.errors import LLMTimeout
from tests.llm.test_offline import synthetic_annotations


class Rewriter:
    """A stand-in for a real LLM: applies ``rewrite`` to the text it is asked to paraphrase."""

    def __init__(self, rewrite: Callable[[str], str], name: str = "rewriter") -> None:
        self.rewrite = rewrite
        self._name = name
        self.calls = 0

    @property
    def name(self) -> str:
        return self._name

    def complete(self, request: CompletionRequest) -> Completion:
        self.calls += 1
        assert request.context is not None and request.context["task"] == "paraphrase"
        assert request.messages[1].content == request.context["text"]
        return Completion(self.rewrite(request.context["text"]), "rewrite-model", "stop")


def _freer(text: str) -> str:
    text = re.sub(r"^(The robot|The agent)", "Our little machine", text)
    text = re.sub(r"^(Can|Could) you", "Would you kindly", text)
    return '"' + text.replace(", then ", ", and after a while ").replace(" passes ", " rolls past ") + '"'


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> tuple[list, list]:  # type: ignore[type-arg]
    annotations = synthetic_annotations(40, seed=13)
    log = tmp_path_factory.mktemp("job") / "log.jsonl"
    result = describe(annotations, TemplateBackend(0), log_path=log, seed=2, progress=False)
    return list(result.descriptions), annotations


def test_valid_rewordings_in_the_same_order_are_accepted(tmp_path: Path, job: tuple[list, list]) -> None:  # type: ignore[type-arg]
    descriptions, annotations = job
    result = paraphrase(descriptions, annotations, Rewriter(_freer), log_path=tmp_path / "p.jsonl", progress=False)
    changed = [(d, r) for d, r in zip(descriptions, result.records, strict=True) if _freer(d.text).strip('"') != d.text]
    assert changed
    for original, record in changed:
        assert record.accepted, record
        assert record.original == original.text and record.candidate == _freer(original.text).strip('"')
    by_index = {d.trajectory_index: d for d in result.descriptions}
    for original, record in changed:
        new = by_index[original.trajectory_index]
        assert new.text == record.candidate and new.backend == "rewriter" and new.model == "rewrite-model"
        assert new.style == original.style and new.seed == original.seed
    unchanged = [r for r in result.records if not r.accepted]
    assert all(r.reasons == ("unchanged",) for r in unchanged)
    assert 0 < result.acceptance_rate <= 1


def test_rewordings_that_break_the_rules_keep_the_original(tmp_path: Path, job: tuple[list, list]) -> None:  # type: ignore[type-arg]
    descriptions, annotations = job

    validator = Validator(paper_layout())
    by_index = {a.trajectory_index: a for a in annotations}
    absent = {}
    for d in descriptions:
        present, _ = validator.contents(by_index[d.trajectory_index])
        absent[d.text] = next(o.name for o in paper_layout().objects if o.name not in present)

    def add_object(text: str) -> str:
        return text.rstrip(".?") + f", and then it naps on the {absent[text]}."

    def swap(text: str) -> str:
        mentions = Validator(paper_layout()).mentions(text)
        names = [m for m in mentions if m.kind == "object"]
        if len(names) < 2 or names[0].matches(names[-1]):
            return "Something else entirely at step forty."
        a, b = names[0], names[-1]
        return text[: a.start] + b.surface + text[a.end : b.start] + a.surface + text[b.end :]

    for rewrite, reason in [(add_object, "hallucinated_object"), (swap, "order_changed")]:
        log = tmp_path / f"{reason}.jsonl"
        result = paraphrase(descriptions, annotations, Rewriter(rewrite), log_path=log, progress=False)
        assert [d.text for d in result.descriptions] == [d.text for d in descriptions]
        assert not any(r.accepted for r in result.records)
        if reason == "order_changed":
            assert any(reason in r.reasons for r in result.records)
        else:
            assert all(any(x.startswith(reason) for x in r.reasons) for r in result.records)
    placeholder = [d for d in descriptions if "<DESCRIPTOR>" in d.text]
    assert placeholder
    result = paraphrase(
        placeholder,
        annotations,
        Rewriter(lambda t: t.replace("<DESCRIPTOR>", "the goal")),
        log_path=tmp_path / "d.jsonl",
        progress=False,
    )
    assert all("descriptor_lost" in r.reasons for r in result.records)


def test_log_resumes_and_errors_are_retried(tmp_path: Path, job: tuple[list, list]) -> None:  # type: ignore[type-arg]
    descriptions, annotations = job
    log = tmp_path / "p.jsonl"

    class Flaky(Rewriter):
        def complete(self, request: CompletionRequest) -> Completion:
            if self.calls < 5:
                self.calls += 1
                raise LLMTimeout("slow")
            return super().complete(request)

    flaky = Flaky(_freer)
    first = paraphrase(descriptions[:10], annotations, flaky, log_path=log, progress=False, concurrency=1)
    errors = [r for r in first.records if r.candidate is None]
    assert len(errors) == 5 and all(r.reasons == ("error:LLMTimeout",) for r in errors)
    assert [d.text for d, r in zip(first.descriptions, first.records, strict=True) if r.candidate is None] == [
        d.text for d, r in zip(descriptions[:10], first.records, strict=True) if r.candidate is None
    ]
    again = Rewriter(_freer)
    second = paraphrase(descriptions[:10], annotations, again, log_path=log, progress=False)
    assert again.calls == 5  # only the errored ones
    assert all(r.candidate is not None for r in second.records)
    records = [r for r in read_jsonl(log) if r.get("type") == "paraphrase"]
    assert len(records) == 15


def test_same_order_collapses_repeats_and_compares_places() -> None:
    v = Validator(paper_layout())
    assert same_order("Go from the fridge past the stove.", "Leave the refrigerator, then pass by the oven.", v)
    assert same_order("Pass the stove, the stove again, then the bed.", "Pass the stove and then the bed.", v)
    assert not same_order("Pass the stove, then the bed.", "Pass the bed, then the stove.", v)
    assert not same_order("Pass the stove.", "Pass the stove on the gray tile.", v)
    assert same_order("Stop by the wood cabinet.", "Stop by the cabinet.", v)
