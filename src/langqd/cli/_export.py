"""The ``export minari`` command: a repertoire (and its descriptions) as a local Minari dataset."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from langqd.cli._stages import fail
from langqd.errors import ConfigError, InputError

__all__ = ["cmd_export"]


def _export_descriptions(path: Path, source: Path, layout_name: str) -> tuple[list[Any], Path | None]:
    """``export minari --descriptions``: the description records, checked to be of the ``--repertoire`` ``source``.

    ``path`` is a describe stage directory (or its descriptions.jsonl): the repertoire files its
    annotate stage read (SHA-256 in that manifest) must be those of ``source`` (a repertoire
    stage, or a saved Repertoire folder), and a stage ``source`` must have the same maze
    (:func:`~langqd.pipeline.same_world`), else a ConfigError. A describer log outside a stage
    directory records no repertoire: only its layout name is checked. Returns the records and
    the describe stage directory (None for a lone log).
    """
    import hashlib
    import json

    from langqd.llm import read_descriptions
    from langqd.pipeline import find_upstream, read_manifest, require_stage, same_world

    stage_dir = path if path.is_dir() else path.parent
    if not path.exists() or (path.is_dir() and not (path / "manifest.json").is_file()):
        raise InputError(
            f"--descriptions {path} is neither a describe stage directory (manifest.json) nor a describer log; "
            "pass e.g. runs/x/describe"
        )
    if not (stage_dir / "manifest.json").is_file():  # a lone describer log: its header names the layout
        try:
            with open(path, encoding="utf-8") as handle:
                head = json.loads(handle.readline())
        except ValueError:  # not JSON, or not UTF-8: not a describer log, read_descriptions says so
            head = None
        if isinstance(head, dict) and head.get("layout") not in (None, layout_name):
            raise ConfigError(
                f"--descriptions {path} describe trajectories of layout {head.get('layout')!r}, but the repertoire "
                f"{source} was made on {layout_name!r}; pass the descriptions of this repertoire"
            )
        return read_descriptions(path), None
    manifest = require_stage(stage_dir, "describe", what="the --descriptions input", allow_incomplete=True)
    log = manifest.output("descriptions")
    if path.is_file() and path.resolve() != log.resolve():
        raise InputError(f"--descriptions {path} is not the describe stage's log {log}; pass {stage_dir}")
    described = find_upstream(stage_dir, "repertoire")
    staged = (source / "manifest.json").is_file()
    if staged:
        same_world([stage_dir, source], what="the descriptions and the repertoire")
    recorded = dict(read_manifest(find_upstream(stage_dir, "annotate")).inputs["repertoire"]["files"])
    differ = []
    for name, sha in recorded.items():
        if not staged and name.startswith("repertoire/"):
            name = name.removeprefix("repertoire/")  # a saved Repertoire folder holds the stage's repertoire/ files
        elif not staged:
            continue  # layout.json: a saved folder has none; the descriptions' maze is used
        file = source / name
        if not file.is_file():
            differ.append(name)
            continue
        with open(file, "rb") as handle:
            if hashlib.file_digest(handle, "sha256").hexdigest() != sha:
                differ.append(name)
    if differ:
        raise ConfigError(
            f"--descriptions {stage_dir} describe the repertoire {described}, not --repertoire {source} "
            f"({', '.join(differ)} differ from what its annotate stage read); pass the describe stage made "
            "from this repertoire"
        )
    return read_descriptions(log), stage_dir


def cmd_export(args: argparse.Namespace) -> int:
    """``langqd export minari``: a repertoire (stage directory or saved folder) as a local Minari dataset."""
    import os

    from langqd.envs import MazeConfig, MazeLayout
    from langqd.qd import Repertoire, minari_dataset_exists, to_minari

    source = Path(args.repertoire)
    layout: MazeLayout | None = None  # None: the paper's maze (a saved Repertoire folder records no layout)
    if (source / "manifest.json").is_file():  # a repertoire stage: its recorded layout and [env] settings
        from langqd.pipeline import require_stage, run_world

        manifest = require_stage(source, "repertoire", what="the --repertoire input")
        repertoire = Repertoire.load(manifest.output("repertoire"))
        world = run_world(source)  # not the config again: a relative layout path was relative to another cwd
        layout, maze = world.layout, world.maze
    elif (source / "repertoire.json").is_file():  # a folder written by Repertoire.save
        repertoire = Repertoire.load(source)
        maze = MazeConfig(episode_steps=repertoire.steps)
    else:
        raise InputError(
            f"--repertoire {source} is neither a repertoire stage directory (manifest.json) nor a saved "
            "Repertoire (repertoire.json); pass e.g. runs/x/repertoire"
        )
    descriptions: list[Any] | None = None
    if args.descriptions is not None:
        descriptions, described = _export_descriptions(Path(args.descriptions), source, repertoire.layout_name)
        if layout is None and described is not None:  # a saved folder: the maze its descriptions' run recorded
            from langqd.pipeline import run_world

            world = run_world(described)
            layout, maze = world.layout, world.maze.model_copy(update={"episode_steps": repertoire.steps})
    root = os.environ.get("MINARI_DATASETS_PATH") or None  # made absolute: Minari breaks on a relative one
    try:
        exists = minari_dataset_exists(args.dataset_id, root=root)
    except ImportError as exc:
        return fail(str(exc), 1)
    if exists and not args.overwrite:
        return fail(
            f"the Minari dataset {args.dataset_id!r} exists already (under $MINARI_DATASETS_PATH or "
            "~/.minari/datasets); pass --overwrite to replace it, or choose another --dataset-id"
        )
    dataset = to_minari(
        repertoire,
        args.dataset_id,
        descriptions=descriptions,
        root=root,
        layout=layout,
        config=maze,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    if not args.quiet:
        texts = (  # one record per described elite (to_minari refused duplicates)
            "" if descriptions is None else f", {len(descriptions)} of them with a description"
        )
        print(
            f"minari: wrote {dataset.total_episodes} episodes ({dataset.total_steps} steps){texts} as "
            f"{args.dataset_id!r}; load it with minari.load_dataset(...), rebuild the env (its layout recorded in "
            "the dataset) with dataset.recover_environment()"
        )
    return 0
