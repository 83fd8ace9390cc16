"""Append-only JSONL logs that survive kill -9: whole lines, locked, fsynced per the durability mode.

Shared by every stage that keeps a results log (the describer, the response cache, human
scores): one writer per file (advisory lock), each record one full line, a torn last line
ignored on read, anything else malformed refused with a clear :class:`FormatError`. A
string holding a lone surrogate (which UTF-8 cannot encode) is written with U+FFFD in its
place: a record is never refused for its text, so a job never stops on one answer.
"""

from __future__ import annotations

import json
import os
import re
import sys
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

from langqd.errors import ConfigError, FormatError

__all__ = ["DURABILITIES", "Durability", "JsonlLog", "read_jsonl"]


_SURROGATE = re.compile(r"[\ud800-\udfff]")


def _dumps(record: Mapping[str, Any]) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def _line(record: Mapping[str, Any]) -> bytes:
    """One record as one UTF-8 line; lone surrogates (which UTF-8 cannot hold) become U+FFFD, never an error."""
    text = _dumps(record)
    try:
        return (text + "\n").encode("utf-8")
    except UnicodeEncodeError:
        return (_SURROGATE.sub("\ufffd", text) + "\n").encode("utf-8")


def _lock(fd: int, path: Path) -> None:
    if sys.platform == "win32":  # pragma: no cover - no advisory locks; single writer is then the caller's duty
        return
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ConfigError(
            f"{path} is being written by another process (or another open JsonlLog); "
            "wait for that job to finish or use another path"
        ) from None


def read_jsonl(path: str | os.PathLike[str], *, what: str = "JSONL file") -> list[dict[str, Any]]:
    """Every record of a JSON Lines file, in order; ``[]`` when the file does not exist.

    A torn last line (a crash during its write) is ignored. A line that is not a JSON
    object anywhere else means the file was damaged or is foreign: :class:`FormatError`.
    """
    source = Path(path)
    if not source.exists():
        return []
    data = source.read_bytes()
    lines = data.split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline
    records: list[dict[str, Any]] = []
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FormatError(
                f"{what} {source}, line {number}, is not JSON ({exc}); the file is damaged before its last line "
                "(not a crash artefact): restore it or start a new file"
            ) from exc
        if not isinstance(record, dict):
            raise FormatError(f"{what} {source}, line {number}, is not a JSON object")
        records.append(record)
    if tail.strip():
        try:
            record = json.loads(tail)
        except (json.JSONDecodeError, UnicodeDecodeError):
            record = None  # torn by a crash: ignored, repaired by the next writer
        if isinstance(record, dict):
            records.append(record)
    return records


#: How a :class:`JsonlLog` makes lines durable: ``"line"`` fsyncs every append before it
#: returns; ``"batch"`` fsyncs from a background thread right after (coalescing appends that
#: arrive meanwhile); ``"none"`` never fsyncs. Every mode writes each line whole and unbuffered,
#: so a killed process (``kill -9``) never loses a line that was appended; the modes differ
#: only after a power cut or an OS crash (``"batch"``: the last milliseconds of lines).
Durability = Literal["line", "batch", "none"]
DURABILITIES: tuple[Durability, ...] = ("line", "batch", "none")


class _Syncer:
    """A background thread that fsyncs a file descriptor soon after each poke."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._wake = threading.Event()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="langqd-jsonl-fsync", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stopping:
                return
            try:
                os.fsync(self._fd)
            except OSError:  # pragma: no cover - the descriptor went away; close() fsyncs again
                return

    def poke(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        self._stopping = True
        self._wake.set()
        self._thread.join()


class JsonlLog:
    """An append-only JSON Lines file that survives ``kill -9``: one full line per record, flushed and fsynced.

    Each record is one line written with a single unbuffered ``write`` and then fsynced as
    ``fsync`` says (:data:`Durability`; ``True`` means ``"line"``, ``False`` ``"none"``).
    Opening repairs a torn last line (completes it when it is whole JSON, else cuts it off)
    and takes an exclusive lock, so two jobs never interleave in one file. Appends are
    thread-safe. Use it as a context manager or call :meth:`close` (which fsyncs).
    """

    def __init__(self, path: str | os.PathLike[str], *, fsync: bool | Durability = True) -> None:
        mode = ("line" if fsync else "none") if isinstance(fsync, bool) else fsync
        if mode not in DURABILITIES:
            raise ConfigError(f"fsync must be True, False or one of {list(DURABILITIES)}, got {fsync!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._mode: Durability = mode
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        _lock(fd, self.path)
        self._fd: int | None = fd
        self._mutex = threading.Lock()
        self._syncer: _Syncer | None = None
        self._repair()
        if self._mode == "batch":
            self._syncer = _Syncer(fd)

    @property
    def durability(self) -> Durability:
        """The fsync mode in use."""
        return self._mode

    def _repair(self) -> None:
        assert self._fd is not None
        size = os.fstat(self._fd).st_size
        if size == 0:
            return
        if os.pread(self._fd, 1, size - 1) == b"\n":
            return
        # find the last newline, reading backwards in blocks
        end, cut = size, 0
        while end > 0:
            start = max(0, end - 65536)
            block = os.pread(self._fd, end - start, start)
            at = block.rfind(b"\n")
            if at >= 0:
                cut = start + at + 1
                break
            end = start
        tail = os.pread(self._fd, size - cut, cut)
        try:
            whole = isinstance(json.loads(tail), dict)
        except (json.JSONDecodeError, UnicodeDecodeError):
            whole = False
        if whole:
            self._write(b"\n")
        else:
            os.ftruncate(self._fd, cut)
        if self._mode != "none":
            os.fsync(self._fd)

    def _write(self, data: bytes) -> None:
        if self._fd is None:
            raise ConfigError(f"{self.path}: the log is closed")
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        if self._mode == "line":
            os.fsync(self._fd)
        elif self._syncer is not None:
            self._syncer.poke()

    def append(self, record: Mapping[str, Any]) -> None:
        """Append one record as one line (written whole before returning; fsynced per :attr:`durability`)."""
        line = _line(record)
        with self._mutex:
            self._write(line)

    def append_many(self, records: Iterable[Mapping[str, Any]]) -> None:
        """Append several records with one write and one fsync (each still a whole line)."""
        data = b"".join(_line(r) for r in records)
        if data:
            with self._mutex:
                self._write(data)

    def read(self) -> list[dict[str, Any]]:
        """Every record written so far (see :func:`read_jsonl`)."""
        return read_jsonl(self.path)

    def close(self) -> None:
        """Fsync (unless ``"none"``), release the lock and close the file (idempotent)."""
        with self._mutex:
            if self._fd is None:
                return
            if self._syncer is not None:
                self._syncer.stop()
                self._syncer = None
            try:
                if self._mode != "none":
                    os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> JsonlLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        syncer = getattr(self, "_syncer", None)
        if syncer is not None:
            syncer.stop()
        fd = getattr(self, "_fd", None)
        if fd is not None:
            os.close(fd)

    def __repr__(self) -> str:
        return f"JsonlLog({str(self.path)!r}, fsync={self._mode!r}, open={self._fd is not None})"
