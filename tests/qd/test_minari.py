from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import langqd.qd._minari as minari_module
from langqd.envs import SEMANTIC_MAZE_ID, MazeConfig, SemanticMazeEnv, generate_maze
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd import Repertoire, evaluate_genomes, from_minari, genome_size, merge, minari_dataset_exists, to_minari

pytest.importorskip("minari", reason="minari is an optional extra: pip install 'langqd[minari]'")
pytest.importorskip("h5py", reason="Minari's default storage needs h5py: pip install 'minari[hdf5]'")

CONFIG = MazeConfig(episode_steps=25)
COLUMNS = ("genomes", "observations", "actions", "poses", "generation", "novelty", "source")


def _run(seed: int, n: int, scale: float = 1.0) -> Repertoire:
    genomes = np.random.default_rng(seed).uniform(-scale, scale, (n, genome_size()))
    rollouts = evaluate_genomes(genomes, config=CONFIG)
    return Repertoire.from_rollouts(
        genomes,
        rollouts,
        generation=np.arange(n),
        novelty=np.linspace(0.5, 2.0, n),
        algorithm="novelty_search",
        config_json='{"k": 15}',
        seed=seed,
    )


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    return merge([_run(1, 3), _run(2, 2)])


@pytest.fixture(scope="module")
def clipping() -> Repertoire:
    """Two elites whose policies ask for more than the simulator's wheel speed limit, and one that does not."""
    both = merge([_run(4, 2, scale=3.0), _run(1, 1)])  # large weights: saturated outputs
    over = np.abs(np.asarray(both.actions)).max(axis=(1, 2)) > CONFIG.max_wheel_speed
    assert over.tolist() == [True, True, False]
    return both


def test_round_trip(tmp_path: Path, repertoire: Repertoire) -> None:
    texts = ["go to the fridge", None, "stay near the start", "follow the wall", "turn left"]
    dataset = to_minari(repertoire, "langqd/test-v0", descriptions=texts, root=tmp_path, config=CONFIG)
    assert dataset.total_episodes == 5 and dataset.total_steps == 5 * 25
    back = from_minari("langqd/test-v0", root=tmp_path)
    for name in COLUMNS:
        np.testing.assert_array_equal(getattr(back, name), getattr(repertoire, name), err_msg=name)
    for name in ("layer_sizes", "algorithm", "config_json", "seed", "layout_name"):
        assert getattr(back, name) == getattr(repertoire, name)
    assert back.runs == repertoire.runs
    assert_same_from_dataset = from_minari(dataset)
    np.testing.assert_array_equal(assert_same_from_dataset.genomes, repertoire.genomes)

    # Minari's own view: T + 1 observations, T actions, the BD and description as episode metadata
    episode = dataset[0]
    assert episode.observations.shape == (26, 5) and episode.actions.shape == (25, 2)
    assert episode.infos["pose"].shape == (26, 3)
    assert episode.truncations[-1] and not episode.terminations.any() and not episode.rewards.any()
    metas = list(dataset.storage.get_episode_metadata(range(5)))
    np.testing.assert_array_equal(metas[3]["bd"], repertoire.bds[3])
    assert metas[0]["description"] == "go to the fridge" and "description" not in metas[1]
    assert int(metas[4]["source"]) == 1
    provenance = json.loads(dataset.storage.metadata["langqd_repertoire"])
    assert provenance["format"] == "langqd.repertoire" and provenance["version"] == 1


def test_final_observation_is_the_next_step(tmp_path: Path) -> None:
    genomes = np.random.default_rng(3).uniform(-1.0, 1.0, (2, genome_size()))
    longer = evaluate_genomes(genomes, config=MazeConfig(episode_steps=26))
    shorter = Repertoire.from_rollouts(
        genomes,
        evaluate_genomes(genomes, config=CONFIG),
        generation=0,
        novelty=0.0,
        algorithm="novelty_search",
    )
    dataset = to_minari(shorter, "final-obs-v0", root=tmp_path, config=CONFIG)
    for i in range(2):
        np.testing.assert_array_equal(dataset[i].observations[-1], longer.observations[i, -1])


def test_export_errors(tmp_path: Path, repertoire: Repertoire) -> None:
    with pytest.raises(InputError, match="one entry per elite"):
        to_minari(repertoire, "bad-v0", descriptions=["x"], root=tmp_path, config=CONFIG)
    with pytest.raises(ConfigError, match="made on layout"):
        to_minari(repertoire, "bad-v0", root=tmp_path, layout=generate_maze(seed=0), config=CONFIG)
    with pytest.raises(InputError, match="re-simulating"):
        to_minari(repertoire, "bad-v0", root=tmp_path, config=MazeConfig(episode_steps=25, max_wheel_speed=1.0))
    with pytest.raises(InputError, match="empty"):
        to_minari(repertoire.select([]), "bad-v0", root=tmp_path)
    with pytest.raises(ConfigError, match="episode_steps = 400"):
        to_minari(repertoire, "bad-v0", root=tmp_path, config=MazeConfig())
    to_minari(repertoire, "twice-v0", root=tmp_path, config=CONFIG)
    with pytest.raises(ConfigError, match=r"exists already.*overwrite"):
        to_minari(repertoire, "twice-v0", root=tmp_path, config=CONFIG)


def test_stored_actions_are_the_applied_ones(tmp_path: Path, clipping: Repertoire) -> None:
    """Every stored action lies in the declared space; the policy's unclipped outputs come back via from_minari."""
    dataset = to_minari(clipping, "clip-v0", root=tmp_path, config=CONFIG)
    space = dataset.action_space
    bound = float(SemanticMazeEnv(config=CONFIG).action_space.high[0])  # the env's, not a literal
    raw = np.asarray(clipping.actions)
    assert np.abs(raw).max() > bound  # the fixture's policies do ask for more than the simulator applies
    for i, episode in enumerate(dataset.iterate_episodes()):
        assert all(space.contains(a) for a in episode.actions)
        np.testing.assert_array_equal(episode.actions, np.clip(raw[i], -bound, bound))
    np.testing.assert_array_equal(from_minari(dataset).actions, raw)  # the exact repertoire still


def test_recovered_env_replays_the_episodes(tmp_path: Path, repertoire: Repertoire, clipping: Repertoire) -> None:
    """recover_environment(): reset, step the stored actions, get the stored observations and poses exactly."""
    both = merge([repertoire, clipping])
    dataset = to_minari(both, "langqd/replay-v0", root=tmp_path, config=CONFIG)
    assert dataset.env_spec is not None and dataset.env_spec.id == SEMANTIC_MAZE_ID
    env = dataset.recover_environment()
    assert env.unwrapped.config == CONFIG
    for episode in dataset.iterate_episodes():
        obs, info = env.reset(seed=0)
        observations, poses = [obs], [info["pose"]]
        truncated = False
        for action in episode.actions:
            obs, reward, terminated, truncated, info = env.step(action)
            observations.append(obs)
            poses.append(info["pose"])
            assert reward == 0.0 and not terminated
        assert truncated  # the env ends the episode where the dataset does
        np.testing.assert_array_equal(np.stack(observations), episode.observations)
        np.testing.assert_array_equal(np.stack(poses), episode.infos["pose"])


def test_overwrite_replaces_only_after_success(
    tmp_path: Path, repertoire: Repertoire, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))  # root=None: Minari's own setting is used
    to_minari(repertoire.select([0, 1]), "over-v0", config=CONFIG)
    assert minari_dataset_exists("over-v0") and not minari_dataset_exists("other-v0")

    def broken(*args: Any) -> None:
        """Fails once the new dataset's episodes are written (inside the replacement)."""
        raise RuntimeError("disk full")

    with monkeypatch.context() as patch, pytest.raises(RuntimeError, match="disk full"):
        patch.setattr(minari_module, "_write_metadata", broken)  # a failed overwrite keeps the old dataset
        to_minari(repertoire, "over-v0", config=CONFIG, overwrite=True)
    assert from_minari("over-v0").genomes.shape[0] == 2
    dataset = to_minari(repertoire, "over-v0", config=CONFIG, overwrite=True)
    assert dataset.total_episodes == len(repertoire) and len(from_minari("over-v0")) == len(repertoire)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["over-v0"]  # nothing left aside


def _tree(path: Path) -> list[str]:
    """Every path under ``path`` (relative, sorted): what a refused export must leave as it was."""
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


@pytest.mark.parametrize(
    "dataset_id",
    [
        "../../../x/evil-v0",
        "../evil-v0",
        "ns/../../evil-v0",
        "/abs/evil-v0",
        "ns//evil-v0",
        "ns\\evil-v0",
        "evil.v0",
        "evil-v0/",
        "evil",
        "",
        "ns/./evil-v0",
        "évil-v0",
    ],
)
def test_bad_dataset_ids_are_refused_before_any_file_is_made(
    tmp_path: Path, repertoire: Repertoire, dataset_id: str
) -> None:
    (tmp_path / "x" / "evil-v0").mkdir(parents=True)
    (tmp_path / "x" / "evil-v0" / "keep.txt").write_text("mine")
    root = tmp_path / "a" / "b" / "c"
    before = _tree(tmp_path)
    for overwrite in (False, True):
        with pytest.raises(ConfigError, match="dataset id"):
            to_minari(repertoire, dataset_id, root=root, config=CONFIG, overwrite=overwrite)
        with pytest.raises(ConfigError, match="dataset id"):
            minari_dataset_exists(dataset_id, root=root)
        with pytest.raises(ConfigError, match="dataset id"):
            from_minari(dataset_id, root=root)
        assert _tree(tmp_path) == before  # nothing created, renamed aside or removed, inside or out
    assert (tmp_path / "x" / "evil-v0" / "keep.txt").read_text() == "mine"


def test_a_namespace_linked_outside_the_root_is_refused(tmp_path: Path, repertoire: Repertoire) -> None:
    outside = tmp_path / "outside"
    (outside / "evil-v0").mkdir(parents=True)
    root = tmp_path / "root"
    root.mkdir()
    (root / "ns").symlink_to(outside, target_is_directory=True)
    before = _tree(outside)
    with pytest.raises(ConfigError, match="outside the datasets folder"):
        to_minari(repertoire, "ns/evil-v0", root=root, config=CONFIG, overwrite=True)
    assert _tree(outside) == before


def test_good_dataset_ids_are_accepted(tmp_path: Path, repertoire: Repertoire) -> None:
    for dataset_id in ("plain-v0", "ns/name_2-v11", "a-b/c/d-e-v3", "Up_Case-v1"):
        assert not minari_dataset_exists(dataset_id, root=tmp_path)
    dataset = to_minari(repertoire.select([0]), "a-b/c/d-e-v3", root=tmp_path, config=CONFIG)
    assert dataset.total_episodes == 1 and (tmp_path / "a-b" / "c" / "d-e-v3").is_dir()


def test_foreign_datasets_are_rejected(tmp_path: Path, repertoire: Repertoire) -> None:
    dataset = to_minari(repertoire, "foreign-v0", root=tmp_path, config=CONFIG)
    dataset.storage.update_metadata({"langqd_repertoire": json.dumps({"format": "other", "version": 1})})
    with pytest.raises(FormatError, match="format 'other'"):
        from_minari(dataset)
    dataset.storage.update_metadata({"langqd_repertoire": 3})
    with pytest.raises(FormatError, match="not written by"):
        from_minari(dataset)
    with pytest.raises(FormatError, match="not found"):
        from_minari("missing-v0", root=tmp_path)


def test_missing_minari_gives_install_hint(monkeypatch: pytest.MonkeyPatch, repertoire: Repertoire) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "minari", None)
    with pytest.raises(ImportError, match=r"pip install 'langqd\[minari\]'"):
        to_minari(repertoire, "x-v0")
    with pytest.raises(ImportError, match=r"pip install 'langqd\[minari\]'"):
        from_minari("x-v0")
