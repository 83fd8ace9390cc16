"""The learned route reader: config, forward/read, files, training data from a repertoire, learning, deployment."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from pydantic import ValidationError

import langqd.model
import langqd.model.training
from langqd.annotate import Annotator, AnnotatorConfig, event_program, parse_semantic, route_of
from langqd.envs import BatchSimulator, paper_layout, rollout
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm import Description
from langqd.model import (
    LoadedReader,
    ReadRoute,
    RouteConditioned,
    RouteReader,
    RouteReaderConfig,
    SteeringConfig,
    SteeringModel,
    SteeringPolicy,
    TextTokenizer,
    load_route_reader,
    pretrained_reader,
    save_route_reader,
)
from langqd.model._pretrained import _root
from langqd.model.training import RouteExamples, RouteReaderResult, RouteReaderTrainConfig, RouteReaderTrainer
from langqd.qd import MLPPolicy, Repertoire, genome_size

torch.set_num_threads(1)

PROMPTS = ["go to the fridge", "stay near the starting point", "visit the red tile then stop at the sofa"]
TARGETS = np.array([[66.0, 516.0], [60.0, 450.0], [500.0, 100.0]])
WORLD = 600.0
HORIZON = 400


@pytest.fixture(scope="module")
def tokenizer() -> TextTokenizer:
    return TextTokenizer(vocab_size=200, min_frequency=1).fit(PROMPTS * 2)


def reader_config(tokenizer: TextTokenizer, **overrides: Any) -> RouteReaderConfig:
    values: dict[str, Any] = {
        "vocab_size": tokenizer.vocab_size_,
        "max_text": 24,
        "slots": 3,
        "d_model": 32,
        "heads": 2,
        "layers": 1,
        "frequencies": 2,
        "world_size": WORLD,
        "horizon": HORIZON,
    }
    values.update(overrides)
    return RouteReaderConfig(**values)


def make_reader(tokenizer: TextTokenizer, seed: int = 0, **overrides: Any) -> RouteReader:
    torch.manual_seed(seed)
    return RouteReader(reader_config(tokenizer, **overrides)).eval()


def steering_config(tokenizer: TextTokenizer) -> SteeringConfig:
    return SteeringConfig(
        vocab_size=tokenizer.vocab_size_,
        max_text=24,
        text_embd=32,
        text_layers=1,
        hidden=48,
        n_block=2,
        cross_at=(0,),
        frequencies=2,
    )


def describe(row: int, text: str, *, valid: bool = True) -> Description:
    return Description(row, "narrative", text, "test", "m", "ab" * 32, 0, valid=valid)


# -- the public names ---------------------------------------------------------------------------------------
def test_public_names_are_exported() -> None:
    for name in (
        "LoadedReader",
        "ReadRoute",
        "RouteReader",
        "RouteReaderConfig",
        "RouteConditioned",
        "load_route_reader",
        "save_route_reader",
        "pretrained_reader",
    ):
        assert name in langqd.model.__all__ and hasattr(langqd.model, name), name
    for name in ("RouteExamples", "RouteReaderTrainConfig", "RouteReaderTrainer", "RouteReaderResult"):
        assert name in langqd.model.training.__all__ and hasattr(langqd.model.training, name), name


# -- configuration ----------------------------------------------------------------------------------------
def test_config_refuses_bad_shapes_with_messages_naming_the_fields(tokenizer: TextTokenizer) -> None:
    with pytest.raises(ValidationError, match=r"d_model=30 must be a multiple of heads=4"):
        reader_config(tokenizer, d_model=30, heads=4)
    for slots in (0, 17):
        with pytest.raises(ValidationError, match="slots"):
            reader_config(tokenizer, slots=slots)
    with pytest.raises(ValidationError, match="vocab_size"):
        reader_config(tokenizer, vocab_size=4)
    with pytest.raises(ValidationError, match="unknown"):
        reader_config(tokenizer, unknown=1)
    cfg = reader_config(tokenizer, d_model=48, heads=4, slots=16)
    assert cfg.slots == 16 and cfg.d_model % cfg.heads == 0


# -- forward and read --------------------------------------------------------------------------------------
def test_forward_shapes_and_ranges(tokenizer: TextTokenizer) -> None:
    reader = make_reader(tokenizer)
    ids, mask = tokenizer.encode_batch(PROMPTS)
    with torch.no_grad():
        points, steps, logits = reader(torch.from_numpy(ids), torch.from_numpy(mask), torch.from_numpy(TARGETS))
        moved, _, _ = reader(torch.from_numpy(ids), torch.from_numpy(mask), torch.from_numpy(TARGETS[::-1].copy()))
    assert points.shape == (3, 3, 2) and steps.shape == (3, 3) and logits.shape == (3, 3)
    assert float(points.min()) >= 0.0 and float(points.max()) <= 1.0
    assert float(steps.min()) >= 0.0 and float(steps.max()) <= 1.0
    assert torch.isfinite(logits).all()
    # the prediction depends on the target it is given
    assert not torch.allclose(points, moved)


def test_forward_refuses_a_prompt_over_max_text(tokenizer: TextTokenizer) -> None:
    reader = make_reader(tokenizer, max_text=8)
    ids = torch.full((1, 9), 5, dtype=torch.long)
    with pytest.raises(InputError, match="max_text=8"):
        reader(ids, torch.ones(1, 9, dtype=torch.bool), torch.tensor([[100.0, 100.0]]))
    # read() cuts an over-long prompt to the budget instead
    (reading,) = reader.read(tokenizer, [" ".join(PROMPTS)], TARGETS[:1])
    assert len(reading) <= reader.config.slots


def test_read_gives_ordered_waypoints_in_the_world(tokenizer: TextTokenizer) -> None:
    reader = make_reader(tokenizer)
    readings = reader.read(tokenizer, PROMPTS, TARGETS, threshold=0.01)  # untrained: every slot ~0.5
    ids, mask = tokenizer.encode_batch(PROMPTS)
    with torch.no_grad():
        points, _, logits = reader(torch.from_numpy(ids), torch.from_numpy(mask), torch.from_numpy(TARGETS))
    for i, (reading, prompt) in enumerate(zip(readings, PROMPTS, strict=True)):
        assert isinstance(reading, ReadRoute) and reading.prompt == prompt
        k = len(reading)
        assert k == reader.config.slots
        assert reading.points.shape == (k, 2) and reading.steps.shape == (k,) and reading.confidence.shape == (k,)
        assert reading.steps.dtype == np.int64
        assert np.all(np.diff(reading.steps) >= 0)
        assert reading.steps.min() >= 1 and reading.steps.max() <= HORIZON - 1
        assert reading.points.min() >= 0.0 and reading.points.max() <= WORLD
        np.testing.assert_allclose(reading.points, points[i].double().numpy() * WORLD, rtol=1e-6)
        np.testing.assert_allclose(reading.confidence, torch.sigmoid(logits[i]).double().numpy(), rtol=1e-6)
    # a prompt's waypoints are its slots up to the first one below the threshold
    for threshold in (0.3, 0.5, 0.7):
        prob = torch.sigmoid(logits).numpy()
        for i, reading in enumerate(reader.read(tokenizer, PROMPTS, TARGETS, threshold=threshold)):
            below = np.flatnonzero(prob[i] < threshold)
            assert len(reading) == (int(below[0]) if below.size else reader.config.slots)
            assert np.all(reading.confidence >= threshold)
    assert all(len(r) == 0 for r in reader.read(tokenizer, PROMPTS, TARGETS, threshold=0.99))


def test_read_is_deterministic_and_independent_of_the_batch(tokenizer: TextTokenizer) -> None:
    a, b = make_reader(tokenizer, seed=4), make_reader(tokenizer, seed=4)
    b.train()
    ra, rb = a.read(tokenizer, PROMPTS, TARGETS, threshold=0.1), b.read(tokenizer, PROMPTS, TARGETS, threshold=0.1)
    assert b.training  # read() leaves the module's mode as it found it
    for x, y in zip(ra, rb, strict=True):
        assert np.array_equal(x.points, y.points) and np.array_equal(x.steps, y.steps)
        assert np.array_equal(x.confidence, y.confidence)
    (alone,) = a.read(tokenizer, PROMPTS[:1], TARGETS[:1], threshold=0.1)  # no padding: the shortest prompt
    np.testing.assert_allclose(alone.points, ra[0].points, atol=1e-3)
    other = make_reader(tokenizer, seed=5).read(tokenizer, PROMPTS, TARGETS, threshold=0.1)
    assert not np.allclose(other[0].points, ra[0].points)


def test_read_refuses_bad_input(tokenizer: TextTokenizer) -> None:
    reader = make_reader(tokenizer)
    for threshold in (0.0, 1.0, -0.5, 1.5):
        with pytest.raises(InputError, match="threshold"):
            reader.read(tokenizer, PROMPTS, TARGETS, threshold=threshold)
    for targets in (TARGETS[:2], np.zeros((3, 3)), np.array([[1.0, np.nan]] * 3)):
        with pytest.raises(InputError, match=r"targets must be finite, of shape \(3, 2\)"):
            reader.read(tokenizer, PROMPTS, targets)
    with pytest.raises(InputError, match="wrap one prompt in a list"):
        reader.read(tokenizer, "go to the fridge", TARGETS[:1])
    with pytest.raises(InputError, match="non-empty"):
        reader.read(tokenizer, [], np.zeros((0, 2)))


# -- files ----------------------------------------------------------------------------------------------------
def test_save_load_round_trip(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    reader = make_reader(tokenizer, seed=2)
    extra = {"trained_on": "unit test", "val_point_error": 12.5, "history": [{"step": 1.0}]}
    out = save_route_reader(tmp_path / "r", reader, tokenizer, extra=extra)
    assert out == tmp_path / "r"
    assert {p.name for p in out.iterdir()} >= {"reader.json", "reader.safetensors", "tokenizer.json"}
    loaded = load_route_reader(out)
    assert isinstance(loaded, LoadedReader) and not loaded.model.training
    assert loaded.extra == extra and loaded.model.config == reader.config
    for (name, x), y in zip(reader.state_dict().items(), loaded.model.state_dict().values(), strict=True):
        assert torch.equal(x, y), name
    assert loaded.tokenizer.encode(PROMPTS[2]).tolist() == tokenizer.encode(PROMPTS[2]).tolist()
    mine = reader.read(tokenizer, PROMPTS, TARGETS, threshold=0.2)
    theirs = loaded.read(PROMPTS, TARGETS, threshold=0.2)
    for x, y in zip(mine, theirs, strict=True):
        assert np.array_equal(x.points, y.points) and np.array_equal(x.steps, y.steps)
        assert np.array_equal(x.confidence, y.confidence)
    assert load_route_reader(save_route_reader(tmp_path / "bare", reader, tokenizer)).extra == {}


def test_damaged_or_foreign_readers_are_refused(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    reader = make_reader(tokenizer)
    good = save_route_reader(tmp_path / "good", reader, tokenizer)

    flipped = save_route_reader(tmp_path / "flipped", reader, tokenizer)
    weights = flipped / "reader.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="checksum"):
        load_route_reader(flipped)

    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match="save_route_reader"):
        load_route_reader(tmp_path / "empty")

    foreign = save_route_reader(tmp_path / "foreign", reader, tokenizer)
    (foreign / "reader.json").write_text(json.dumps({"format": "something.else", "version": 1}))
    with pytest.raises(FormatError):
        load_route_reader(foreign)

    garbage = save_route_reader(tmp_path / "garbage", reader, tokenizer)
    (garbage / "reader.json").write_text("{not json")
    with pytest.raises(FormatError):
        load_route_reader(garbage)

    wider = save_route_reader(tmp_path / "wider", reader, tokenizer)
    manifest = json.loads((wider / "reader.json").read_text())
    manifest["config"]["d_model"] = 64
    (wider / "reader.json").write_text(json.dumps(manifest))
    with pytest.raises(FormatError, match="do not fit"):
        load_route_reader(wider)

    missing = save_route_reader(tmp_path / "missing", reader, tokenizer)
    (missing / "reader.safetensors").unlink()
    with pytest.raises(FormatError, match="not found"):
        load_route_reader(missing)

    assert isinstance(load_route_reader(good), LoadedReader)  # the good copy still loads


def test_pretrained_reader_says_when_none_is_shipped() -> None:
    if (_root() / "paper-maze-reader").exists():
        pytest.skip("a paper-maze reader is shipped")
    with pytest.raises(ConfigError, match="no pretrained route reader for 'paper-maze'"):
        pretrained_reader("paper-maze")
    with pytest.raises(ConfigError, match="no pretrained route reader for 'nowhere'"):
        pretrained_reader("nowhere")


# -- training data from a repertoire ------------------------------------------------------------------------
ANNOTATOR = AnnotatorConfig(every=10, radius=60.0)  # wide and dense, so random robots pass objects
SLOTS = 2


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    genomes = np.random.default_rng(0).uniform(-1, 1, (48, genome_size()))
    runs = rollout(MLPPolicy(genomes), BatchSimulator(n=48), steps=200)
    return Repertoire.from_rollouts(genomes, runs, generation=0, novelty=0.0, algorithm="test")


def test_examples_pair_each_description_with_its_trajectorys_route(
    repertoire: Repertoire, tokenizer: TextTokenizer
) -> None:
    layout = paper_layout()
    rows = [0, 2, 5, 5, 13, 30, 43, 47]  # in row order, as build() returns them; two texts for row 5
    texts = [f"the robot wanders, path {i}" for i in range(len(rows))]
    descriptions = [describe(r, t) for r, t in zip(rows, texts, strict=True)]
    descriptions += [describe(1, "an invalid answer", valid=False), describe(3, "   ")]  # both dropped
    ex = RouteExamples.build(
        repertoire, descriptions, tokenizer, layout=layout, slots=SLOTS, annotator=ANNOTATOR, exclude_end=False
    )
    assert len(ex) == len(rows)
    assert ex.trajectory.tolist() == rows
    ids, mask = tokenizer.encode_batch(texts)
    assert np.array_equal(ex.ids, ids) and np.array_equal(ex.mask, mask)
    np.testing.assert_array_equal(ex.targets, repertoire.bds[rows])

    annotations = Annotator(ANNOTATOR, layout=layout).annotate_many(repertoire)
    lengths = []
    for i, row in enumerate(rows):
        program = event_program(annotations[row])
        full = route_of(program)
        lengths.append(len(full))
        expected = full[:SLOTS]
        k = len(expected)
        assert ex.routes[i] == expected
        assert ex.present[i].tolist() == [True] * k + [False] * (SLOTS - k)
        first_visit: dict[str, int] = {}
        for event in program.events:
            if event.kind == "object":
                first_visit.setdefault(event.name, event.timestep)
        assert ex.steps[i, :k].tolist() == [first_visit[name] for name in expected]
        np.testing.assert_array_equal(ex.points[i, :k], repertoire.poses[row, ex.steps[i, :k], :2])
        for name, point in zip(expected, ex.points[i, :k], strict=True):  # the robot was near it there
            # the annotator's radius is in annotation units: compare in that frame (positions are world)
            near = layout.to_annotation_frame(np.asarray(layout.object_named(name).position))
            gap = np.linalg.norm(layout.to_annotation_frame(point[None])[0] - near)
            assert gap <= ANNOTATOR.radius + 1e-6, (row, name, gap)
        assert not ex.points[i, k:].any() and not ex.steps[i, k:].any()
    assert max(lengths) > SLOTS and min(lengths) < SLOTS  # both truncation and empty slots were exercised

    # with exclude_end the objects near the final position are the end, not waypoints
    ended = RouteExamples.build(
        repertoire, descriptions, tokenizer, layout=layout, slots=8, annotator=ANNOTATOR, exclude_end=True
    )
    for i, row in enumerate(rows):
        program = event_program(annotations[row])
        ending = {parse_semantic(entry)[1] for entry in program.end_objects}
        assert ended.routes[i] == tuple(name for name in route_of(program) if name not in ending)
    assert any(
        len(a) < len(b)
        for a, b in zip(ended.routes, (route_of(event_program(annotations[r])) for r in rows), strict=True)
    )

    picked = ex.select(np.array([3, 0]))
    assert picked.trajectory.tolist() == [rows[3], rows[0]] and picked.routes == (ex.routes[3], ex.routes[0])
    np.testing.assert_array_equal(picked.points, ex.points[[3, 0]])

    # a plain mapping row -> text works too, and rows= keeps one split's descriptions only
    mapped = RouteExamples.build(
        repertoire,
        {0: "a", 13: "b", 30: "c"},
        tokenizer,
        layout=layout,
        rows=[13, 30],
        slots=SLOTS,
        annotator=ANNOTATOR,
        exclude_end=False,
    )
    assert mapped.trajectory.tolist() == [13, 30]
    np.testing.assert_array_equal(mapped.points, ex.points[[4, 5]])


def test_examples_refuse_descriptions_they_cannot_use(repertoire: Repertoire, tokenizer: TextTokenizer) -> None:
    layout = paper_layout()
    n = len(repertoire)
    with pytest.raises(InputError, match=f"trajectories \\[{n}\\] but the repertoire has {n}"):
        RouteExamples.build(repertoire, [describe(0, "ok"), describe(n, "too far")], tokenizer, layout=layout)
    with pytest.raises(InputError, match="no valid description"):
        RouteExamples.build(repertoire, [describe(0, "bad", valid=False), describe(1, "")], tokenizer, layout=layout)
    with pytest.raises(InputError, match="no valid description"):
        RouteExamples.build(repertoire, [], tokenizer, layout=layout)


# -- learning ----------------------------------------------------------------------------------------------
WAYPOINTS = {"statue": (150.0, 420.0, 120), "fridge": (450.0, 150.0, 260)}  # x, y, step
WORDS = tuple(WAYPOINTS)


def synthetic_examples(tokenizer: TextTokenizer, n: int = 96, slots: int = 2) -> RouteExamples:
    """Pairs of examples with the same end and different words: only the words say which waypoint."""
    rng = np.random.default_rng(0)
    ends = np.array([[100.0, 100.0], [500.0, 500.0], [300.0, 100.0], [500.0, 300.0]])
    texts, targets, points, steps, routes = [], [], np.zeros((n, slots, 2)), np.zeros((n, slots), np.int64), []
    for i in range(n):
        word = WORDS[i % 2]
        x, y, t = WAYPOINTS[word]
        texts.append(f"pass the {word} then go to the end")
        targets.append(ends[(i // 2) % len(ends)] + rng.uniform(-5, 5, 2))
        points[i, 0], steps[i, 0] = (x, y), t
        routes.append((word,))
    present = np.zeros((n, slots), dtype=bool)
    present[:, 0] = True
    ids, mask = tokenizer.encode_batch(texts)
    return RouteExamples(
        ids=ids,
        mask=mask,
        targets=np.array(targets),
        points=points,
        steps=steps,
        present=present,
        trajectory=np.arange(n, dtype=np.int64),
        routes=tuple(routes),
    )


@pytest.fixture(scope="module")
def word_tokenizer() -> TextTokenizer:
    return TextTokenizer(vocab_size=200, min_frequency=1).fit([f"pass the {w} then go to the end" for w in WORDS])


def word_reader_config(tokenizer: TextTokenizer) -> RouteReaderConfig:
    return RouteReaderConfig(
        vocab_size=tokenizer.vocab_size_, max_text=16, slots=2, d_model=32, heads=2, layers=1, frequencies=2
    )


def test_the_reader_learns_the_waypoint_the_words_name(word_tokenizer: TextTokenizer) -> None:
    ex = synthetic_examples(word_tokenizer)
    rc = word_reader_config(word_tokenizer)
    cfg = RouteReaderTrainConfig(
        max_steps=200, batch_size=32, lr=3e-3, min_lr=1e-4, warmup_steps=20, val_fraction=0.25, eval_every=50
    )
    torch.manual_seed(cfg.seed)  # the trainer's initialisation: the error before training
    untrained = RouteReader(rc).eval()
    with torch.no_grad():
        xy, _, _ = untrained(torch.from_numpy(ex.ids), torch.from_numpy(ex.mask), torch.from_numpy(ex.targets))
    initial = float(np.linalg.norm(xy[:, 0].double().numpy() * rc.world_size - ex.points[:, 0], axis=-1).mean())

    result = RouteReaderTrainer(cfg).fit(ex, rc, progress=False)
    assert isinstance(result, RouteReaderResult) and not result.reader.training
    assert [row["step"] for row in result.history] == [50.0, 100.0, 150.0, 200.0]
    for row in result.history:
        assert {"val_point_error", "val_count_accuracy", "val_swap_point_error", "val_own_point_error_paired"} <= set(
            row
        )
    final = result.final
    assert final is result.history[-1]
    assert final["val_point_error"] < 0.2 * initial, (final, initial)
    assert final["val_point_error"] < 40.0
    # swapping in a prompt that names the other waypoint moves the prediction there: the words matter
    assert final["val_swap_point_error"] > 5 * final["val_own_point_error_paired"], final
    assert final["val_count_accuracy"] >= 0.9
    # and reading held-out words gives the named place
    reading = LoadedReader(result.reader, word_tokenizer).read(
        [f"pass the {w} then go to the end" for w in WORDS], [[310.0, 95.0], [310.0, 95.0]]
    )
    for word, read in zip(WORDS, reading, strict=True):
        x, y, t = WAYPOINTS[word]
        assert len(read) == 1
        assert np.linalg.norm(read.points[0] - (x, y)) < 60.0, (word, read.points)
        assert abs(int(read.steps[0]) - t) < 60, (word, read.steps)


def test_training_is_deterministic_for_a_seed(word_tokenizer: TextTokenizer) -> None:
    ex = synthetic_examples(word_tokenizer, n=32)
    rc = word_reader_config(word_tokenizer)

    def fit(seed: int) -> RouteReaderResult:
        cfg = RouteReaderTrainConfig(max_steps=12, batch_size=8, warmup_steps=2, val_fraction=0.25, eval_every=5)
        return RouteReaderTrainer(cfg.model_copy(update={"seed": seed})).fit(ex, rc, progress=False)

    a, b, c = fit(3), fit(3), fit(4)
    assert [row["step"] for row in a.history] == [5.0, 10.0, 12.0]  # the last step is always evaluated
    assert a.history == b.history
    for x, y in zip(a.reader.state_dict().values(), b.reader.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    assert a.history != c.history
    with pytest.raises(InputError, match="at least 2 examples"):
        RouteReaderTrainer().fit(ex.select(np.array([0])), rc, progress=False)


# -- deployment --------------------------------------------------------------------------------------------
def sure_reader(tokenizer: TextTokenizer, seed: int = 0) -> LoadedReader:
    """An untrained reader that is sure every slot holds a waypoint (its existence logit is +6)."""
    model = make_reader(tokenizer, seed=seed)
    with torch.no_grad():
        model.head.weight[3].zero_()
        model.head.bias[3] = 6.0
    return LoadedReader(model, tokenizer, {"note": "test"})


def expected_budgets(steps: np.ndarray, horizon: int) -> np.ndarray:
    return np.maximum(np.diff(np.concatenate([[0], steps, [horizon]])), 5)


def test_condition_with_a_reader_drives_through_its_waypoints(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(steering_config(tokenizer)), tokenizer, seed=3)
    reader = sure_reader(tokenizer)
    robots = policy.condition(PROMPTS, TARGETS, reader=reader, seed=5)
    assert isinstance(robots, RouteConditioned) and robots.routes == ()
    readings = reader.read(PROMPTS, TARGETS)
    horizon = policy.model.config.horizon
    for i, reading in enumerate(readings):
        k = len(reading)
        assert k == reader.model.config.slots
        assert robots._counts[i] == k + 1
        np.testing.assert_array_equal(robots._subgoals[i, :k], reading.points)
        np.testing.assert_array_equal(robots._subgoals[i, k], TARGETS[i])
        np.testing.assert_array_equal(robots._budgets[i, : k + 1], expected_budgets(reading.steps, horizon))

    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        conditioned = policy.condition(PROMPTS, TARGETS, reader=reader, seed=seed)
        assert isinstance(conditioned, RouteConditioned)
        runs = rollout(conditioned, BatchSimulator(n=3), steps=30)
        assert np.all(conditioned.leg < conditioned._counts)
        return runs.poses, runs.actions

    (p1, a1), (p2, _), (_, a3) = run(1), run(1), run(2)
    assert p1.shape == (3, 30, 3) and np.isfinite(p1).all()
    assert np.array_equal(p1, p2) and not np.array_equal(a1, a3)
    # no reader: the plain steering policy, straight for the target
    plain = policy.condition(PROMPTS, TARGETS)
    assert not isinstance(plain, RouteConditioned)


def test_condition_with_a_reader_and_no_target_ends_where_the_planner_ends(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(steering_config(tokenizer)), tokenizer)
    reader = sure_reader(tokenizer)
    prompts = ["go to the fridge", "visit the red tile then stop at the sofa"]
    ends = np.array([r.points[-1] for r in policy.routes(prompts)])
    robots = policy.condition(prompts, reader=reader)
    assert isinstance(robots, RouteConditioned) and robots.routes == ()
    readings = reader.read(prompts, ends)
    for i, reading in enumerate(readings):
        k = len(reading)
        assert robots._counts[i] == k + 1
        np.testing.assert_allclose(robots._subgoals[i, k], ends[i])
        np.testing.assert_array_equal(robots._subgoals[i, :k], reading.points)
    planned = policy.condition(prompts)  # without a reader, the planner's whole route
    assert isinstance(planned, RouteConditioned) and len(planned.routes) == 2


def test_from_reading_pads_legs_and_spends_the_predicted_steps(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(steering_config(tokenizer)), tokenizer, seed=1)
    ids, mask = tokenizer.encode_batch(PROMPTS)
    nothing = ReadRoute(PROMPTS[0], np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0))
    one = ReadRoute(PROMPTS[1], np.array([[300.0, 300.0]]), np.array([7]), np.array([0.9]))
    two = ReadRoute(PROMPTS[2], np.array([[300.0, 300.0], [400.0, 100.0]]), np.array([5, 5]), np.array([0.9, 0.8]))
    robots = RouteConditioned.from_reading(policy, ids, mask, [nothing, one, two], TARGETS, seed=1)
    horizon = policy.model.config.horizon
    assert robots._counts.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(robots._subgoals[0], [TARGETS[0]] * 3)
    np.testing.assert_array_equal(robots._subgoals[1], [[300.0, 300.0], TARGETS[1], TARGETS[1]])
    np.testing.assert_array_equal(robots._subgoals[2], [[300.0, 300.0], [400.0, 100.0], TARGETS[2]])
    assert robots._budgets.tolist() == [[horizon, 0, 0], [7, horizon - 7, 0], [5, 5, horizon - 5]]
    rollout(robots, BatchSimulator(n=3), steps=12)
    assert robots.leg.tolist() == [0, 1, 2]  # each leg is left when its predicted steps are spent
    with pytest.raises(InputError, match="2 readings but 3 targets"):
        RouteConditioned.from_reading(policy, ids, mask, [one, two], TARGETS, seed=1)


def test_with_reader_returns_a_reading_copy(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(steering_config(tokenizer)), tokenizer, seed=2)
    reader = sure_reader(tokenizer)
    reading = policy.with_reader(reader)
    assert reading is not policy and reading.reader is reader and policy.reader is None
    assert reading.model is policy.model and reading.tokenizer is policy.tokenizer
    robots = reading.condition(PROMPTS, TARGETS, seed=4)
    explicit = policy.condition(PROMPTS, TARGETS, seed=4, reader=reader)
    assert isinstance(robots, RouteConditioned) and isinstance(explicit, RouteConditioned)
    np.testing.assert_array_equal(robots._subgoals, explicit._subgoals)
    np.testing.assert_array_equal(robots._budgets, explicit._budgets)
    assert np.array_equal(
        rollout(robots, BatchSimulator(n=3), steps=10).poses, rollout(explicit, BatchSimulator(n=3), steps=10).poses
    )
    assert not isinstance(policy.condition(PROMPTS, TARGETS), RouteConditioned)
    cleared = reading.with_reader(None)
    assert cleared.reader is None and not isinstance(cleared.condition(PROMPTS, TARGETS), RouteConditioned)
    with pytest.raises(InputError, match="LoadedReader"):
        policy.with_reader(reader.model)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="single str"):
        reading.condition("go to the fridge", TARGETS[:1])
