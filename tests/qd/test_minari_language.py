"""Issue 24, item 4: Minari datasets keep the language (texts per episode) and embed any layout in their env_spec."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from langqd.envs import SEMANTIC_MAZE_ID, MazeConfig, MazeLayout, generate_maze, layout_to_json
from langqd.errors import InputError
from langqd.llm import Description
from langqd.qd import Repertoire, evaluate_genomes, genome_size, minari_dataset_exists, minari_descriptions, to_minari

minari = pytest.importorskip("minari", reason="minari is an optional extra: pip install 'langqd[minari]'")
pytest.importorskip("h5py", reason="Minari's default storage needs h5py: pip install 'minari[hdf5]'")

CONFIG = MazeConfig(episode_steps=25)
N = 5


def _repertoire(seed: int, n: int = N, layout: MazeLayout | None = None) -> Repertoire:
    genomes = np.random.default_rng(seed).uniform(-1.0, 1.0, (n, genome_size()))
    rollouts = evaluate_genomes(genomes, layout=layout, config=CONFIG)
    return Repertoire.from_rollouts(genomes, rollouts, generation=0, novelty=1.0, algorithm="novelty_search")


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    return _repertoire(0)


def _record(row: int, text: str, style: Any = "instruction") -> Description:
    return Description(
        trajectory_index=row, style=style, text=text, backend="template", model="grammar-v1", prompt_hash="ab12", seed=7
    )


def _metas(dataset: Any) -> list[dict[str, Any]]:
    return list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))


def test_description_records_are_matched_by_trajectory_index(tmp_path: Path, repertoire: Repertoire) -> None:
    """Records given out of order land on their own rows; text and style stored, never a repr."""
    records = [_record(3, "Go to the sofa, then stop."), _record(0, "Wander near the start.", style="narrative")]
    dataset = to_minari(repertoire, "lang/records-v0", descriptions=records, root=tmp_path, config=CONFIG)
    texts = ["Wander near the start.", None, None, "Go to the sofa, then stop.", None]
    assert minari_descriptions(dataset) == texts
    assert minari_descriptions("lang/records-v0", root=tmp_path) == texts  # by id, read back from disk
    metas = _metas(dataset)
    assert metas[0]["description_style"] == "narrative" and metas[3]["description_style"] == "instruction"
    assert metas[3]["description_model"] == "grammar-v1" and metas[3]["description_prompt_hash"] == "ab12"
    assert "description" not in metas[1] and "description_style" not in metas[1]
    stored = [str(v) for m in metas for v in m.values()]
    assert not any("Description(" in v or "trajectory_index" in v for v in stored)  # the bug: a repr


def test_a_mapping_of_rows_to_texts(tmp_path: Path, repertoire: Repertoire) -> None:
    mapping: dict[Any, str | None] = {4: "Turn left at the wall.", np.int64(1): "Reach the fridge.", 2: None}
    dataset = to_minari(repertoire, "lang/mapping-v0", descriptions=mapping, root=tmp_path, config=CONFIG)
    assert minari_descriptions(dataset) == [None, "Reach the fridge.", None, None, "Turn left at the wall."]
    assert "description_style" not in _metas(dataset)[1]  # a bare text has no style


def test_plain_texts_with_none_for_some(tmp_path: Path, repertoire: Repertoire) -> None:
    texts = ["Café, then the bathtub — quickly.", None, "Stay put.", None, np.str_("Follow the wall.")]
    dataset = to_minari(repertoire, "lang/texts-v0", descriptions=texts, root=tmp_path, config=CONFIG)
    assert minari_descriptions(dataset) == [None if t is None else str(t) for t in texts]
    no_texts = to_minari(repertoire, "lang/none-v0", root=tmp_path, config=CONFIG)
    assert minari_descriptions(no_texts) == [None] * N


@pytest.mark.parametrize(
    ("descriptions", "message"),
    [
        ("one text for all", "got str"),
        ([1, 2, 3, 4, 5], r"descriptions\[0\] is a int, not a text"),
        ([object()] * N, r"descriptions\[0\] is a object, not a text"),
        (["a", "b"], "one entry per elite"),
        (["a", "", "c", "d", "e"], "empty text"),
        ({"0": "text"}, "integer row"),
        ({True: "text"}, "integer row"),
        ({9: "text"}, "outside the repertoire's rows 0..4"),
        ({0: _record(0, "a record is not a text")}, r"descriptions\[0\] is a Description, not a text"),
        ([_record(0, "a"), "b"], "among description records"),
        ([_record(0, "a"), _record(0, "b")], "two descriptions have trajectory_index 0"),
        ([_record(7, "a")], r"trajectory_index is 7, outside"),
        ({"a", "b"}, "got set"),
        (42, "got int"),
    ],
)
def test_bad_descriptions_are_refused_before_any_file(
    tmp_path: Path, repertoire: Repertoire, descriptions: Any, message: str
) -> None:
    with pytest.raises(InputError, match=message):
        to_minari(repertoire, "lang/bad-v0", descriptions=descriptions, root=tmp_path, config=CONFIG)
    assert not minari_dataset_exists("lang/bad-v0", root=tmp_path)


def test_the_paper_maze_dataset_keeps_its_spec(tmp_path: Path, repertoire: Repertoire) -> None:
    dataset = to_minari(repertoire, "lang/paper-v0", root=tmp_path, config=CONFIG)
    assert dataset.env_spec.id == SEMANTIC_MAZE_ID
    assert set(dataset.env_spec.kwargs) == {"config"}  # the paper's maze is the env's default: no layout


@pytest.fixture(scope="module")
def maze() -> MazeLayout:
    return generate_maze(4, 4, loops=1, seed=3, objects=["lamp", "piano", "aquarium"], name="four-by-four")


def test_a_generated_maze_round_trips_through_recover_environment(
    tmp_path: Path, maze: MazeLayout, recwarn: pytest.WarningsRecorder
) -> None:
    """A receiver with the dataset alone rebuilds the maze: the same layout, and the episodes replay exactly."""
    rep = _repertoire(5, n=4, layout=maze)
    assert rep.layout_name == "four-by-four"
    records = [_record(2, "Go to the piano.")]
    to_minari(rep, "lang/maze-v0", descriptions=records, root=tmp_path, layout=maze, config=CONFIG)
    assert not [w for w in recwarn if "env_spec" in str(w.message)]  # no "records no env_spec" warning any more

    with pytest.MonkeyPatch.context() as patch:  # a fresh load from disk, as a receiver would
        patch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
        dataset = minari.load_dataset("lang/maze-v0")
    spec = dataset.env_spec
    assert spec.id == SEMANTIC_MAZE_ID and spec.kwargs["layout"] == json.loads(json.dumps(layout_to_json(maze)))
    env = dataset.recover_environment()
    assert layout_to_json(env.unwrapped.layout) == layout_to_json(maze)  # walls, objects, tiles, start
    assert env.unwrapped.config == CONFIG
    for episode in dataset.iterate_episodes():
        obs, info = env.reset(seed=0)
        observations, poses = [obs], [info["pose"]]
        for action in episode.actions:
            obs, _, _, _, info = env.step(action)
            observations.append(obs)
            poses.append(info["pose"])
        np.testing.assert_array_equal(np.stack(observations), episode.observations)
        np.testing.assert_array_equal(np.stack(poses), episode.infos["pose"])
    assert minari_descriptions(dataset) == [None, None, "Go to the piano.", None]


def test_a_custom_maze_named_like_the_papers_is_embedded(tmp_path: Path, maze: MazeLayout) -> None:
    """The layout is compared whole, not by name: a maze that only borrows the paper's name is embedded too."""
    from langqd.envs import layout_from_json, paper_layout

    impostor = layout_from_json({**layout_to_json(maze), "name": paper_layout().name})
    rep = _repertoire(6, n=2, layout=impostor)
    dataset = to_minari(rep, "lang/impostor-v0", root=tmp_path, layout=impostor, config=CONFIG)
    assert dataset.env_spec.kwargs["layout"]["walls"] == layout_to_json(maze)["walls"]
    assert layout_to_json(dataset.recover_environment().unwrapped.layout) == layout_to_json(impostor)
