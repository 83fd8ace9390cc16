"""Where Minari keeps datasets: importing it, its datasets folder, dataset ids, and replacing a dataset safely."""

from __future__ import annotations

import contextlib
import importlib
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from langqd.errors import ConfigError

__all__ = [
    "INSTALL_HINT",
    "check_dataset_id",
    "dataset_path",
    "datasets_folder",
    "datasets_root",
    "import_minari",
    "minari_dataset_exists",
    "replacing",
]

INSTALL_HINT = "pip install 'langqd[minari]' (or: pip install 'minari[hdf5]')"
_ID_SEGMENT = r"[A-Za-z0-9_-]+"
# Minari's ``(namespace/)name-vN``, in ASCII: segments of [A-Za-z0-9_-] joined by single slashes.
_DATASET_ID_RE = re.compile(rf"(?:{_ID_SEGMENT}/)*{_ID_SEGMENT}-v[0-9]+")


def import_minari() -> Any:
    """Import minari lazily, with an install hint when it (or its storage backend) is missing."""
    try:
        return importlib.import_module("minari")
    except ImportError as exc:
        raise ImportError(f"langqd's Minari export needs the optional extra minari: {INSTALL_HINT}") from exc


@contextlib.contextmanager
def datasets_root(root: str | os.PathLike[str] | None) -> Iterator[None]:
    """Point Minari at ``root`` (its ``MINARI_DATASETS_PATH``) for the duration of the block."""
    if root is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())  # Minari breaks on a relative path
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def check_dataset_id(dataset_id: object) -> str:
    """``dataset_id`` if it is a Minari id ``[namespace/]name-vN`` that names a folder under the root; else ConfigError.

    The grammar is Minari's, kept to ASCII: the name and each namespace segment are made of
    ``[A-Za-z0-9_-]``, the version is a non-negative integer, and segments are joined by single
    ``/`` (Minari allows nested namespaces). So no ``..`` or ``.``, no absolute path, no
    backslash and no empty segment can reach the file system. Checked before any file is made.
    """
    if not isinstance(dataset_id, str) or not _DATASET_ID_RE.fullmatch(dataset_id):
        raise ConfigError(
            f"invalid Minari dataset id {dataset_id!r}: use [namespace/]name-vN (e.g. langqd/maze-v0), the name and "
            "namespace made of letters A-Z a-z, digits, '_' and '-' (no '.', no absolute path, no backslash)"
        )
    return dataset_id


def datasets_folder() -> Path:
    """Minari's datasets folder (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``), as Minari finds it.

    The same rule as ``minari.storage.get_dataset_path``, without its side effect of creating the folder.
    """
    root = os.environ.get("MINARI_DATASETS_PATH")
    return Path(root) if root is not None else Path.home() / ".minari" / "datasets"


def dataset_path(dataset_id: str) -> Path:
    """Where Minari keeps (or would keep) ``dataset_id`` under the current ``MINARI_DATASETS_PATH``.

    ConfigError, before any file is made, for an id outside Minari's grammar or one whose folder
    would resolve (through a symbolic link, say) outside the datasets folder.
    """
    check_dataset_id(dataset_id)
    root = datasets_folder().resolve()
    target = (root / dataset_id).resolve()
    if target == root or not target.is_relative_to(root):
        raise ConfigError(
            f"Minari dataset id {dataset_id!r} resolves to {target}, outside the datasets folder {root} "
            "(a namespace folder links elsewhere?); choose another dataset id"
        )
    root_mod = importlib.import_module("minari.storage.datasets_root_dir")
    return Path(root_mod.get_dataset_path(dataset_id))


@contextlib.contextmanager
def replacing(path: Path, overwrite: bool, dataset_id: str) -> Iterator[None]:
    """Refuse an existing dataset unless ``overwrite``; then replace it only once the new one is complete.

    The old dataset is moved to a hidden sibling (Minari lists no hidden folder), the block
    writes the new one, and the old one is deleted afterwards; if the block fails, the partial
    new dataset is removed and the old one moved back, so a failed export never loses data.
    """
    if not path.exists():
        yield
        return
    if not overwrite:
        raise ConfigError(
            f"the Minari dataset {dataset_id!r} exists already ({path}); pass overwrite=True "
            "(langqd export minari --overwrite) to replace it, or choose another dataset id"
        )
    aside = path.with_name(f".{path.name}.replaced-{os.getpid()}")
    if aside.exists():
        shutil.rmtree(aside)
    path.rename(aside)
    try:
        yield
    except BaseException:
        if path.exists():
            shutil.rmtree(path)
        aside.rename(path)
        raise
    shutil.rmtree(aside)


def minari_dataset_exists(dataset_id: str, *, root: str | os.PathLike[str] | None = None) -> bool:
    """Whether the local Minari datasets folder (``root``, else ``$MINARI_DATASETS_PATH``) holds ``dataset_id``."""
    import_minari()
    with datasets_root(root):
        return dataset_path(dataset_id).exists()
