"""The event judge: parsing the describer's grammar back, and scoring prompts against event programs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from langqd.annotate import Annotator, event_program
from langqd.envs import Trajectory, paper_layout
from langqd.errors import ConfigError, InputError
from langqd.evaluate import EventJudge, Judgement, check_judge
from langqd.evaluate.judges import ParsedPrompt, Place, parse_prompt, route_places
from langqd.llm import STYLES
from langqd.llm._vocabulary import object_aliases
from langqd.llm.offline import DESCRIPTOR, WORDINGS, realise


def path_through(waypoints: list[tuple[float, float]], steps: int = 400) -> Trajectory:
    """Straight segments through annotation-frame waypoints (walls ignored: the annotator does not care)."""
    layout = paper_layout()
    wp = np.array(waypoints, dtype=np.float64)
    s = np.linspace(0.0, len(wp) - 1, steps)
    i = np.minimum(s.astype(int), len(wp) - 2)
    frac = (s - i)[:, None]
    world = layout.from_annotation_frame(wp[i] * (1 - frac) + wp[i + 1] * frac)
    poses = np.concatenate([world, np.zeros((steps, 1))], axis=1)
    return Trajectory(np.zeros((steps, 5), np.float32), np.zeros((steps, 2), np.float32), poses)


# fridge, up the west side past the bathtub, the fan and the wood cabinet, then east to the sofa
FRIDGE_TO_SOFA = Annotator().annotate(path_through([(22.0, 28.0), (40.0, 97.0), (25.0, 170.0), (167.0, 180.0)]))
IDLE_AT_FRIDGE = Annotator().annotate(path_through([(20.0, 40.0), (22.0, 42.0)]))


def test_route_of_the_fridge_to_sofa_path() -> None:
    route = route_places(event_program(FRIDGE_TO_SOFA))
    names = [p.name for p in route]
    assert names[:2] == ["pink", "fridge"] and names[-1] == "sofa"
    assert [p.name for p in route if p.kind == "object"] == ["fridge", "bathtub", "fan", "wood cabinet", "sofa"]


def test_order_matters() -> None:
    judge = EventJudge()
    right = judge.judge("Go from the fridge to the sofa.", FRIDGE_TO_SOFA)
    wrong = judge.judge("Go from the sofa to the fridge.", FRIDGE_TO_SOFA)
    assert right.parsed and wrong.parsed
    assert right.details["order"] == 1.0 and wrong.details["order"] == 0.5
    assert right.details["final"] == 1.0 and wrong.details["final"] == 0.0
    assert right.details["recall"] == wrong.details["recall"] == 1.0
    assert wrong.score < right.score
    longer = judge.judge("Go from the fridge past the fan and the bathtub to the sofa.", FRIDGE_TO_SOFA)
    assert longer.details["order"] == pytest.approx(3 / 4)  # fridge, fan, bathtub, sofa vs route order


def test_a_place_never_visited_lowers_recall() -> None:
    judge = EventJudge()
    visited = judge.judge("Go from the fridge past the fan to the sofa.", FRIDGE_TO_SOFA)
    unvisited = judge.judge("Go from the fridge past the bed to the sofa.", FRIDGE_TO_SOFA)
    assert visited.details["recall"] == 1.0
    assert unvisited.details["recall"] == pytest.approx(2 / 3)
    assert unvisited.details["missed"] == ("bed",)
    assert unvisited.score < visited.score
    # the objects passed but not named are "extra" and lower precision (not the fridge: it is at the start)
    assert visited.details["extra"] == ("bathtub", "wood cabinet")
    assert visited.details["precision"] == pytest.approx(3 / 5)  # fridge, fan, sofa of five objects


def test_free_text_is_reported_unparsed() -> None:
    text = "The robot wanders around the kitchen for a while before heading to the sofa."
    parsed = parse_prompt(text)
    assert not parsed.parsed and parsed.places == () and parsed.final is None
    assert parsed.unparsed_reason is not None and "wanders" in parsed.unparsed_reason
    result = EventJudge().judge(text, FRIDGE_TO_SOFA)
    assert not result.parsed and math.isnan(result.score)
    assert "prompt not understood" in result.reasoning and result.details["prompt_parsed"] is False
    # lenient: a best effort over the places it can name, flagged as such
    lenient = EventJudge(lenient=True).judge(text, FRIDGE_TO_SOFA)
    assert lenient.parsed and lenient.details["prompt_parsed"] is False and lenient.details["final"] == 1.0
    assert "lenient reading" in lenient.reasoning


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("", "empty prompt"),
        ("   ", "empty prompt"),
        ("Go to the cabinet.", "ambiguous name 'cabinet'"),
        ("Go to the red area.", "bare colour"),
        ("Go to the sofa 3 times.", "characters"),
        ("Don't go to the sofa.", "negation"),
        ("Stay near the starting point and go to the bed.", "contradiction"),
        ("Go somewhere nice.", "words outside"),
        ("Go over there.", "names no place"),
    ],
)
def test_unparsed_reasons(text: str, reason: str) -> None:
    parsed = parse_prompt(text)
    assert not parsed.parsed and parsed.unparsed_reason is not None and reason in parsed.unparsed_reason
    assert parsed.places == () and not parsed.idle


def test_names_aliases_relations_and_tiles() -> None:
    parsed = parse_prompt(
        "Set off just north of the refrigerator, cut across on the south west side of the tub, drive across the "
        "grey patch and at last come to rest close beside the couch, on the blue floor."
    )
    assert parsed.parsed
    assert parsed.places == (
        Place("object", "fridge", "north of"),
        Place("object", "bathtub", "south west of"),
        Place("tile", "gray"),
        Place("object", "sofa", "on"),
        Place("tile", "blue"),
    )
    assert parsed.start == Place("object", "fridge", "north of")
    assert parsed.final == Place("object", "sofa", "on") and parsed.end_tile == "blue"
    assert parse_prompt("Go north-east of the statue.").final == Place("object", "statue", "north east of")
    assert parse_prompt("Go northeast of the statue.").final == Place("object", "statue", "north east of")
    assert parse_prompt("Go to the file cabinet.").final == Place("object", "file cabinet")  # not "cabinet"
    assert parse_prompt("Go to the sofa from the fridge.").places[0] == Place("object", "fridge")  # route order


def test_idle_prompts() -> None:
    judge = EventJudge()
    for text in (
        "Stay near the start.",
        "Stay near the starting point.",
        "Can you make a policy that barely moves from its starting point?",
        "The robot holds its position near the start, just north of the fridge.",
    ):
        parsed = parse_prompt(text)
        assert parsed.parsed and parsed.idle and parsed.final is None, text
        assert judge.judge(text, IDLE_AT_FRIDGE).score == 1.0, text
        assert judge.judge(text, FRIDGE_TO_SOFA).score == 0.0, text
    # staying put at the wrong place
    assert judge.judge("Stay where you are, next to the sofa.", IDLE_AT_FRIDGE).score == 0.0
    # a move prompt on an idle path
    idle = judge.judge("Go from the fridge to the sofa.", IDLE_AT_FRIDGE)
    assert idle.details["moved"] == 0.0 and idle.score < 0.5


def test_descriptor() -> None:
    text = f"Can you make a policy that goes from the fridge, passing the fan, to {DESCRIPTOR}?"
    parsed = parse_prompt(text)
    assert parsed.parsed and parsed.descriptor and parsed.final is None
    assert [p.name for p in parsed.places] == ["fridge", "fan"]
    result = EventJudge().judge(text, FRIDGE_TO_SOFA)
    assert result.details["final"] is None and result.details["descriptor"] is True and result.score >= 0.8


def test_final_relation() -> None:
    judge = EventJudge()
    on = judge.judge("Go from the fridge and stop next to the sofa.", FRIDGE_TO_SOFA)
    side = judge.judge("Go from the fridge and stop just north of the sofa.", FRIDGE_TO_SOFA)
    assert on.details["final"] == 1.0 and side.details["final"] == 0.75
    tile = judge.judge("Go from the fridge and stop on the blue tile.", FRIDGE_TO_SOFA)
    wrong_tile = judge.judge("Go from the fridge and stop on the red tile.", FRIDGE_TO_SOFA)
    assert tile.details["final"] == 1.0 and wrong_tile.details["final"] == 0.0
    both = judge.judge("Go from the fridge and stop next to the sofa, on the red tile.", FRIDGE_TO_SOFA)
    assert both.details["final"] == 0.5


def _programs(n: int, seed: int) -> list:  # type: ignore[type-arg]
    rng = np.random.default_rng(seed)
    annotator = Annotator()
    out = []
    for k in range(n):
        if k % 8 == 0:
            waypoints = [(20.0, 50.0), (22.0, 53.0)]
        else:
            waypoints = [(20.0, 50.0)] + [tuple(rng.uniform(12.0, 188.0, 2)) for _ in range(rng.integers(2, 6))]
        out.append(annotator.annotate(path_through(waypoints)))  # type: ignore[arg-type]
    return out


def test_every_grammar_sentence_parses_back() -> None:
    """Round trip: realise(program) -> parse_prompt recovers the places, start, end and idle flag; scores are high."""
    aliases = {k: list(v) for k, v in object_aliases(paper_layout()).items()}
    judge = EventJudge()
    scores = []
    for k, annotation in enumerate(_programs(40, 3)):
        program = event_program(annotation)
        for style in STYLES:
            for wording in WORDINGS[:2]:
                sentence = realise(program, style, wording=wording, seed=k, aliases=aliases)
                parsed = parse_prompt(sentence.text)
                assert parsed.parsed, (sentence.text, parsed.unparsed_reason)
                assert [p.name for p in parsed.places] == [p for p in sentence.places if p != DESCRIPTOR]
                assert parsed.idle == program.idle and parsed.descriptor == sentence.descriptor
                if parsed.start is not None:
                    assert parsed.start.name == program.start.name
                if not program.idle and not sentence.descriptor:
                    assert parsed.final is not None and parsed.final.name == program.end.name, sentence.text
                result = judge.judge(sentence.text, annotation)
                assert result.parsed
                scores.append(result.score)
    assert min(scores) >= 0.8 and float(np.median(scores)) == 1.0


def test_mismatched_prompts_score_lower() -> None:
    aliases = {k: list(v) for k, v in object_aliases(paper_layout()).items()}
    annotations = [a for a in _programs(24, 7) if not event_program(a).idle]
    judge = EventJudge()
    own, other = [], []
    for k, annotation in enumerate(annotations):
        text = realise(event_program(annotation), "instruction", seed=k, aliases=aliases).text
        own.append(judge.judge(text, annotation).score)
        other.append(judge.judge(text, annotations[(k + 5) % len(annotations)]).score)
    assert np.mean(own) > np.mean(other) + 0.3


def test_details_weights_and_names() -> None:
    result = EventJudge().judge("Go from the fridge past the bed to the sofa.", FRIDGE_TO_SOFA)
    for key in ("recall", "precision", "order", "final", "moved", "raw_score", "asked", "visited", "missed", "route"):
        assert key in result.details
    assert result.score == pytest.approx(round(result.details["raw_score"] + 1e-9, 1))
    assert isinstance(result, Judgement) and result.judge == "event"
    recall_only = EventJudge(recall_weight=1.0, precision_weight=0, order_weight=0, final_weight=0, moved_weight=0)
    assert recall_only.name == "event(recall=1,precision=0,order=0,final=0,moved=0)"
    assert recall_only.judge("Go from the fridge past the bed to the sofa.", FRIDGE_TO_SOFA).score == 0.7
    assert EventJudge(lenient=True).name == "event(lenient)"
    with pytest.raises(ConfigError):
        EventJudge(order_weight=-1.0)
    with pytest.raises(ConfigError):
        EventJudge(recall_weight=0, precision_weight=0, order_weight=0, final_weight=0, moved_weight=0)
    with pytest.raises(InputError):
        EventJudge().judge("Go to the sofa.", "not an annotation")  # type: ignore[arg-type]
    with pytest.raises(InputError):
        parse_prompt(3)  # type: ignore[arg-type]
    assert isinstance(parse_prompt("Go to the sofa."), ParsedPrompt)
    assert parse_prompt("Go to the sofa.").to_json()["final"] == {"kind": "object", "name": "sofa", "relation": None}


def test_check_judge_passes() -> None:
    check_judge(EventJudge())
    check_judge(EventJudge(lenient=True))
