"""Export a repertoire as a Minari offline-RL dataset, and read it back (optional extra ``minari``).

One Minari episode per elite, following Minari's conventions: ``observations`` has T + 1
entries (the first T are the policy's inputs, the last is the observation after the final
step, recomputed exactly by re-simulating that step), ``actions`` the T commands the simulator
applied (the policy's outputs clipped to the env's ``action_space``, so every stored action
lies in the declared space), zero ``rewards`` (QD has no reward), no terminations and a
truncation at the last step, and ``infos["pose"]`` the T + 1 world poses (start pose first).
Per-episode metadata holds ``bd``, ``genome``, ``generation``, ``novelty``, ``source``, for an
elite with a description its text (``description``) and, when known, the description's
``description_style``, ``description_backend``, ``description_model`` and
``description_prompt_hash``, and, for an elite whose policy asked for more than the simulator
applies, ``policy_actions`` (the unclipped outputs); the repertoire's provenance goes into the
dataset metadata under ``langqd_repertoire``, so that :func:`from_minari` rebuilds the exact
:class:`Repertoire` and :func:`minari_descriptions` gives back the texts.

The dataset records an ``env_spec``: the registered ``langqd/SemanticMaze-v0`` with the maze as
JSON kwargs: the settings (``config``) and, for any layout but the paper's, the layout itself
(``layout``, a layout file's JSON), so ``dataset.recover_environment()`` builds the very env the
episodes came from, a generated or hand-made maze included; the maze is deterministic (no
observation noise, no random start), so ``reset()`` and then stepping an episode's ``actions``
gives back its ``observations`` exactly.

Where Minari keeps datasets (ids, folders, a safe replace) is ``_minari_storage.py``; how the
descriptions given are matched to episodes is ``_minari_texts.py``.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from langqd._core._progress import ProgressBar
from langqd.envs import (
    BatchSimulator,
    MazeConfig,
    MazeLayout,
    SemanticMazeEnv,
    layout_or_paper,
    layout_to_json,
    paper_layout,
)
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd._minari_storage import check_dataset_id, dataset_path, datasets_root, import_minari, replacing
from langqd.qd._minari_texts import DESCRIPTION, Descriptions, EpisodeText, episode_texts
from langqd.qd._repertoire import Repertoire, provenance_json, provenance_kwargs
from langqd.qd._repertoire_files import FORMAT_NAME, FORMAT_VERSION

__all__ = ["from_minari", "minari_descriptions", "to_minari"]

_METADATA_KEY = "langqd_repertoire"
# Minari warns about every optional field left empty; these are the ones we may leave empty on purpose.
_EMPTY_FIELD_WARNINGS = (r"`(code_permalink|author|author_email|eval_env)` is set to None",)
_POLICY_ACTIONS = "policy_actions"


def _final_observations(repertoire: Repertoire, layout: MazeLayout, config: MazeConfig) -> np.ndarray:
    """The (N, D) observations after each trajectory's last step, by re-simulating that step exactly.

    The step starts from the stored pose before it. Actions are stored as float32, but a
    policy that rounds to one decimal (the default) drove the simulator with the float64
    one-decimal values, so both candidates are tried per robot; the one that reproduces the
    stored final pose wins.
    """
    n = len(repertoire)
    last = np.asarray(repertoire.actions[:, -1], dtype=np.float64)
    obs = np.empty((n, repertoire.obs_dim), dtype=np.float32)
    done = np.zeros(n, dtype=bool)
    for candidate in (last, np.round(last, 1)):
        sim = BatchSimulator(layout, config, n=n)
        sim.reset()
        if repertoire.steps > 1:
            before = repertoire.poses[:, -2]
            sim.set_poses(before)
        step_obs = sim.step(candidate)
        match = ~done & np.all(sim.poses == repertoire.poses[:, -1], axis=1)
        obs[match] = step_obs[match]
        done |= match
    if not done.all():
        raise InputError(
            f"re-simulating the last step of elite {int(np.flatnonzero(~done)[0])} does not reproduce its final "
            f"pose; pass the layout and config the repertoire was made with (layout_name is "
            f"{repertoire.layout_name!r})"
        )
    return obs


def _env_spec(layout: MazeLayout, config: MazeConfig) -> Any:
    """The registered ``langqd/SemanticMaze-v0`` spec with the maze as JSON kwargs, for any layout.

    Minari stores the spec as JSON, so only plain data goes in its kwargs: the maze settings
    (``config``: the env validates a mapping as a :class:`MazeConfig`) and, unless the layout is
    the paper's (the env's default; those datasets stay as they were), the layout as a layout
    file's JSON (``layout``: the env reads a mapping with :func:`~langqd.envs.layout_from_json`).
    """
    from langqd.envs import register_envs

    kwargs: dict[str, Any] = {"config": config.model_dump(mode="json")}
    data = layout_to_json(layout)
    if data != layout_to_json(paper_layout()):  # compared whole: a custom maze may reuse the paper's name
        kwargs["layout"] = data
    return dataclasses.replace(register_envs(), kwargs=kwargs)


def _check_export(
    repertoire: Repertoire,
    descriptions: object,
    layout: MazeLayout | None,
    config: MazeConfig | None,
) -> tuple[MazeLayout, MazeConfig, list[EpisodeText]]:
    """Validate :func:`to_minari`'s inputs; the layout and config to export with (defaults filled in), the texts."""
    if not isinstance(repertoire, Repertoire):
        raise InputError(f"to_minari takes a Repertoire, got {type(repertoire).__name__}")
    n = len(repertoire)
    if n == 0:
        raise InputError("cannot export an empty repertoire: Minari datasets need at least one episode")
    texts = episode_texts(descriptions, n)
    layout = layout_or_paper(layout)
    if layout.name != repertoire.layout_name:
        raise ConfigError(
            f"the repertoire was made on layout {repertoire.layout_name!r} but layout is {layout.name!r}; "
            "pass the MazeLayout it was made with"
        )
    cfg = config if config is not None else MazeConfig(episode_steps=repertoire.steps)
    if cfg.obs_dim != repertoire.obs_dim:
        raise ConfigError(f"config has {cfg.obs_dim} observations per step but the repertoire {repertoire.obs_dim}")
    if cfg.episode_steps != repertoire.steps:
        raise ConfigError(
            f"config has episode_steps = {cfg.episode_steps} but the repertoire's episodes have {repertoire.steps} "
            "steps; pass the MazeConfig the repertoire was made with"
        )
    return layout, cfg, texts


def _env_spaces(layout: MazeLayout, config: MazeConfig) -> tuple[Any, Any]:
    """The env's observation and (Box) action spaces: the dataset's, what the simulator really takes."""
    from gymnasium import spaces

    env = SemanticMazeEnv(layout, config)
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    if not isinstance(action_space, spaces.Box):  # pragma: no cover - the maze's actions are a Box
        raise ConfigError(f"the env's action space must be a Box to clip the actions into, got {action_space}")
    return observation_space, action_space


def _episode_buffers(
    buffers_mod: Any,
    repertoire: Repertoire,
    layout: MazeLayout,
    final_obs: np.ndarray,
    applied: np.ndarray,
    bar: ProgressBar,
) -> Iterator[Any]:
    """The episodes one by one (Minari writes them as they come: no second copy of the repertoire)."""
    start = np.array([layout.start.x, layout.start.y, layout.start.theta], dtype=np.float64)
    t = repertoire.steps
    rewards = np.zeros(t, dtype=np.float64)
    terminations = np.zeros(t, dtype=bool)
    truncations = np.zeros(t, dtype=bool)
    truncations[-1] = True
    for i in range(len(repertoire)):
        yield buffers_mod.EpisodeBuffer(
            id=i,
            observations=np.concatenate([repertoire.observations[i], final_obs[i : i + 1]]),
            actions=applied[i],
            rewards=rewards,
            terminations=terminations,
            truncations=truncations,
            infos={"pose": np.concatenate([start[None], repertoire.poses[i]])},
        )
        bar.update(1)


def _write_metadata(
    dataset: Any,
    repertoire: Repertoire,
    texts: Sequence[EpisodeText],
    policy_actions: np.ndarray,
    applied: np.ndarray,
) -> None:
    """Write the repertoire's provenance as dataset metadata, and each elite's as its episode's.

    An episode's metadata: BD, genome, generation, novelty, source, the description's entries
    (where given) and the policy's unclipped actions (where the simulator clipped them).
    """
    provenance = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **provenance_json(repertoire)}
    dataset.storage.update_metadata({_METADATA_KEY: json.dumps(provenance, sort_keys=True)})
    clipped = np.any(applied != policy_actions, axis=(1, 2))
    metadatas = []
    for i in range(len(repertoire)):
        meta: dict[str, Any] = {
            "bd": np.array(repertoire.bds[i]),
            "genome": np.array(repertoire.genomes[i]),
            "generation": int(repertoire.generation[i]),
            "novelty": float(repertoire.novelty[i]),
            "source": int(repertoire.source[i]),
        }
        meta.update(texts[i] or {})
        if clipped[i]:
            meta[_POLICY_ACTIONS] = np.array(policy_actions[i])
        metadatas.append(meta)
    dataset.storage.update_episode_metadata(metadatas, range(len(repertoire)))


def to_minari(
    repertoire: Repertoire,
    dataset_id: str,
    *,
    descriptions: Descriptions | None = None,
    root: str | os.PathLike[str] | None = None,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> Any:
    """Write ``repertoire`` as the local Minari dataset ``dataset_id`` and return the ``MinariDataset``.

    ``descriptions`` become episode metadata (``description``, the text itself): one text (or
    None) per elite in row order, ``langqd.llm.Description`` records (as ``read_descriptions``
    gives them, matched to rows by ``trajectory_index``, their style, backend, model and prompt
    hash kept too) or a mapping row -> text; anything else (a record's repr, an empty text)
    raises :class:`InputError`. :func:`minari_descriptions` reads the texts back. ``root`` is the
    datasets folder (default: Minari's, ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
    ``layout`` and ``config`` must be those the repertoire was made with (default: the paper's
    maze and settings); they give the spaces (those of :class:`~langqd.envs.SemanticMazeEnv`),
    the clip of the stored actions, the final observations and the recorded ``env_spec`` (the
    layout embedded, so ``dataset.recover_environment()`` rebuilds any maze).
    ``dataset_id`` is Minari's ``[namespace/]name-vN`` (letters, digits, ``_`` and ``-``); any
    other id, or one whose folder would fall outside the datasets folder, raises
    :class:`ConfigError` before any file is made. An existing ``dataset_id`` raises
    :class:`ConfigError` unless ``overwrite`` (the old dataset is deleted only once the new one
    is written). ``progress`` shows a bar over the episodes.
    Read episode metadata back with ``dataset.storage.get_episode_metadata(indices)``. Needs
    ``minari`` (an optional extra) and a Minari storage backend (``h5py``, the default).
    """
    # Long only with its docstring and keyword signature: the code itself is 34 lines.
    minari = import_minari()
    buffers_mod = importlib.import_module("minari.data_collector")
    check_dataset_id(dataset_id)  # before any work; where it resolves is checked with the root set, below
    layout, cfg, texts = _check_export(repertoire, descriptions, layout, config)
    n = len(repertoire)
    final_obs = _final_observations(repertoire, layout, cfg)
    observation_space, action_space = _env_spaces(layout, cfg)
    policy_actions = np.asarray(repertoire.actions)
    applied = np.clip(policy_actions, action_space.low, action_space.high).astype(action_space.dtype)
    env_spec = _env_spec(layout, cfg)
    with datasets_root(root), warnings.catch_warnings():
        for pattern in _EMPTY_FIELD_WARNINGS:
            warnings.filterwarnings("ignore", message=pattern, category=UserWarning)
        with replacing(dataset_path(dataset_id), overwrite, dataset_id):
            try:
                with ProgressBar(total=n, desc="minari", enabled=progress) as bar:
                    dataset = minari.create_dataset_from_buffers(
                        dataset_id=dataset_id,
                        # Minari only iterates it: episodes are written as they come
                        buffer=_episode_buffers(buffers_mod, repertoire, layout, final_obs, applied, bar),
                        env=env_spec,
                        algorithm_name=repertoire.algorithm,
                        author=author,
                        author_email=author_email,
                        code_permalink=code_permalink,
                        observation_space=observation_space,
                        action_space=action_space,
                        description=(
                            f"langqd repertoire: {n} elites of {repertoire.algorithm} on {repertoire.layout_name}"
                        ),
                    )
            except ValueError as exc:  # e.g. a malformed id; Minari's message says why
                raise ConfigError(f"Minari refused to create {dataset_id!r}: {exc}") from exc
            _write_metadata(dataset, repertoire, texts, policy_actions, applied)
    return dataset


def _load(dataset: Any, root: str | os.PathLike[str] | None) -> Any:
    """``dataset`` itself, or the local Minari dataset of that id (FormatError when there is none)."""
    minari = import_minari()
    if isinstance(dataset, str):
        with datasets_root(root):
            dataset_path(dataset)  # the id's checks, before Minari looks for it
            try:
                return minari.load_dataset(dataset)
            except FileNotFoundError as exc:
                raise FormatError(f"Minari dataset {dataset!r} not found locally (root={root!r}): {exc}") from exc
    return dataset


def minari_descriptions(dataset: Any, *, root: str | os.PathLike[str] | None = None) -> list[str | None]:
    """The description text of every episode of a :func:`to_minari` dataset (an id or a ``MinariDataset``).

    In episode order (the repertoire's rows); None for an episode exported without one. The
    description's style, backend, model and prompt hash, where known, are in the same episode
    metadata (``dataset.storage.get_episode_metadata``) under ``description_style`` and so on.
    """
    dataset = _load(dataset, root)
    indices = [int(i) for i in dataset.episode_indices]
    texts: list[str | None] = []
    for meta in dataset.storage.get_episode_metadata(indices):
        value = meta.get(DESCRIPTION)
        texts.append(None if value is None else value.decode() if isinstance(value, bytes) else str(value))
    return texts


def from_minari(dataset: Any, *, root: str | os.PathLike[str] | None = None) -> Repertoire:
    """Rebuild the :class:`Repertoire` that :func:`to_minari` exported (a dataset id or a ``MinariDataset``).

    Raises FormatError for a Minari dataset that langqd did not write (no genomes or provenance).
    """
    dataset = _load(dataset, root)
    storage = dataset.storage
    raw = storage.metadata.get(_METADATA_KEY)
    if not isinstance(raw, str):
        raise FormatError(
            f"Minari dataset {dataset.id!r} has no {_METADATA_KEY!r} metadata: it was not written by "
            "langqd.qd.to_minari, so it holds no genomes to rebuild a Repertoire from"
        )
    try:
        prov = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise FormatError(f"Minari dataset {dataset.id!r}: unreadable {_METADATA_KEY!r} metadata: {exc}") from exc
    if prov.get("format") != FORMAT_NAME or prov.get("version") != FORMAT_VERSION:
        raise FormatError(
            f"Minari dataset {dataset.id!r} holds langqd format {prov.get('format')!r} version "
            f"{prov.get('version')!r}; this langqd reads {FORMAT_NAME!r} version {FORMAT_VERSION}"
        )
    indices = [int(i) for i in dataset.episode_indices]
    metas = list(storage.get_episode_metadata(indices))
    episodes = list(storage.get_episodes(indices))
    try:
        observations = np.stack([np.asarray(ep["observations"])[:-1] for ep in episodes])
        # the policy's own outputs where the simulator clipped them (to_minari keeps them in the metadata)
        actions = np.stack(
            [np.asarray(m.get(_POLICY_ACTIONS, ep["actions"])) for m, ep in zip(metas, episodes, strict=True)]
        )
        poses = np.stack([np.asarray(ep["infos"]["pose"])[1:] for ep in episodes])
        return Repertoire(
            genomes=np.stack([np.asarray(m["genome"]) for m in metas]),
            observations=observations,
            actions=actions,
            poses=poses,
            generation=np.array([int(m["generation"]) for m in metas], dtype=np.int64),
            novelty=np.array([float(m["novelty"]) for m in metas], dtype=np.float64),
            source=np.array([int(m["source"]) for m in metas], dtype=np.int64),
            **provenance_kwargs(prov),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"Minari dataset {dataset.id!r} is not a complete langqd export: {exc}") from exc
