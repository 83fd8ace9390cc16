"""Crash-safe JSON Lines files and a request-hash response cache built on them.

:class:`JsonlLog` appends one complete line per record with a single ``write``, then
flushes and ``fsync`` s it, so a process killed at any point (``kill -9``) leaves every
earlier record intact and at most a torn last line, which :func:`read_jsonl` ignores and
the next :class:`JsonlLog` repairs. One process writes a file at a time (an exclusive
``flock`` on POSIX). The describer's results log and :class:`ResponseCache` use it.

:class:`ResponseCache` maps ``(backend.name, CompletionRequest.hash())`` to the completion;
the hash covers the whole canonical request (messages, sampling settings, seed, context).
:class:`CachedBackend` wraps any backend with it, so re-running a job sends no request that
was answered before. Only completions are stored: never headers, URLs or API keys.
"""

from __future__ import annotations

import inspect
import os
import threading
from pathlib import Path

from langqd._core._jsonl import Durability, JsonlLog, read_jsonl
from langqd.errors import ConfigError, FormatError
from langqd.llm._protocols import LLMBackend
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm.errors import LLMBadRequest

__all__ = ["CachedBackend", "ResponseCache"]

CACHE_FORMAT = "langqd-llm-cache"
CACHE_VERSION = 1


class ResponseCache:
    """Completions on disk, keyed by ``(backend name, CompletionRequest.hash())``, in a JSONL file.

    The file holds a header line and one ``{"backend", "key", "completion"}`` line per
    answer (never a header, URL or key). Loading reads it all; :meth:`put` appends
    crash-safely (the file opens on the first put). ``hits`` and ``misses`` count
    :meth:`get` calls. ``fsync`` is the file's :data:`Durability`. Thread-safe.
    """

    def __init__(self, path: str | os.PathLike[str], *, fsync: bool | Durability = True) -> None:
        self.path = Path(path)
        self._fsync = fsync
        self._entries: dict[tuple[str, str], Completion] = {}
        self._log: JsonlLog | None = None
        self._mutex = threading.Lock()
        self.hits = 0
        self.misses = 0
        for number, record in enumerate(read_jsonl(self.path, what="LLM cache")):
            if number == 0 and "format" in record:
                if record.get("format") != CACHE_FORMAT or record.get("version") != CACHE_VERSION:
                    raise FormatError(
                        f"{self.path} is not a langqd LLM cache of version {CACHE_VERSION} "
                        f"(header {record!r}); use another path"
                    )
                continue
            try:
                key = (str(record["backend"]), str(record["key"]))
                self._entries[key] = Completion.from_json(record["completion"])
            except (KeyError, TypeError, ValueError) as exc:
                raise FormatError(f"{self.path}: record {number + 1} is not a cache entry ({exc!r})") from None

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"ResponseCache({str(self.path)!r}, entries={len(self)}, hits={self.hits}, misses={self.misses})"

    def get(self, backend: str, request: CompletionRequest) -> Completion | None:
        """The stored completion of ``request`` by ``backend`` (a name), or ``None``."""
        with self._mutex:
            found = self._entries.get((backend, request.hash()))
            if found is None:
                self.misses += 1
            else:
                self.hits += 1
            return found

    def put(self, backend: str, request: CompletionRequest, completion: Completion) -> None:
        """Store ``completion`` as the answer of ``backend`` to ``request`` (appended to the file)."""
        key = request.hash()
        record = {"backend": backend, "key": key, "completion": completion.to_json()}
        with self._mutex:
            if self._log is None:
                self._log = JsonlLog(self.path, fsync=self._fsync)
                if self.path.stat().st_size == 0:
                    self._log.append({"format": CACHE_FORMAT, "version": CACHE_VERSION})
            self._log.append(record)
            self._entries[(backend, key)] = completion

    def close(self) -> None:
        """Close the file (the entries stay readable in memory)."""
        with self._mutex:
            if self._log is not None:
                self._log.close()
                self._log = None

    def __enter__(self) -> ResponseCache:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CachedBackend:
    """A backend that answers from a :class:`ResponseCache` first and stores what ``backend`` answers.

    It keeps the wrapped backend's ``name``. When the wrapped backend has an async
    ``acomplete``, the instance has one too (so :func:`~langqd.llm.complete_many` keeps its
    event loop). Errors are never cached.
    """

    def __new__(cls, backend: LLMBackend, cache: ResponseCache) -> CachedBackend:
        if cls is CachedBackend and inspect.iscoroutinefunction(getattr(backend, "acomplete", None)):
            return super().__new__(_AsyncCachedBackend)
        return super().__new__(cls)

    def __init__(self, backend: LLMBackend, cache: ResponseCache) -> None:
        if not isinstance(cache, ResponseCache):
            raise ConfigError(f"cache must be a ResponseCache, got {type(cache).__name__}")
        self.backend = backend
        self.cache = cache

    @property
    def name(self) -> str:
        """The wrapped backend's name."""
        return self.backend.name

    def __repr__(self) -> str:
        return f"CachedBackend({self.backend!r}, {self.cache!r})"

    def _check(self, request: object) -> CompletionRequest:
        if not isinstance(request, CompletionRequest):
            raise LLMBadRequest(f"CachedBackend needs a langqd.llm.CompletionRequest, got {type(request).__name__}")
        return request

    def complete(self, request: CompletionRequest) -> Completion:
        """The cached completion of ``request``, or the wrapped backend's (then stored)."""
        request = self._check(request)
        name = self.backend.name
        found = self.cache.get(name, request)
        if found is not None:
            return found
        completion = self.backend.complete(request)
        self.cache.put(name, request, completion)
        return completion


class _AsyncCachedBackend(CachedBackend):
    """A :class:`CachedBackend` over a backend with ``acomplete``."""

    async def acomplete(self, request: CompletionRequest) -> Completion:
        """The coroutine version of :meth:`complete`."""
        request = self._check(request)
        name = self.backend.name
        found = self.cache.get(name, request)
        if found is not None:
            return found
        completion: Completion = await self.backend.acomplete(request)  # type: ignore[attr-defined]
        self.cache.put(name, request, completion)
        return completion

    async def aclose(self) -> None:
        """Await the wrapped backend's ``aclose()`` when it has one."""
        aclose = getattr(self.backend, "aclose", None)
        if aclose is not None and inspect.iscoroutinefunction(aclose):
            await aclose()
