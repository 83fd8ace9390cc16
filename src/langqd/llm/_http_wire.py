"""The wire pieces of the HTTP backends: default limits, deadlines, bounded body reads, URL checks, error bodies."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import httpx

from langqd._core._validate import is_int, is_number
from langqd.errors import ConfigError

__all__ = ["DEFAULT_MAX_ANSWER_CHARS", "DEFAULT_OLLAMA_TIMEOUT", "DEFAULT_TIMEOUT", "MAX_BODY_BYTES"]

DEFAULT_TIMEOUT = httpx.Timeout(connect=10.0, read=120.0, write=30.0, pool=10.0)
"""Default timeouts of :class:`OpenAICompatibleBackend` (seconds; ``read`` bounds each wait for bytes)."""

DEFAULT_OLLAMA_TIMEOUT = httpx.Timeout(connect=10.0, read=300.0, write=30.0, pool=10.0)
"""Default timeouts of :class:`OllamaBackend`: a longer read, since Ollama may first load the model."""

#: The longest answer (characters) a backend returns by default: longer ones are cut and flagged ``"truncated"``.
DEFAULT_MAX_ANSWER_CHARS = 20_000

#: The largest response body (bytes, after content decoding) read from a server; larger ones are refused.
MAX_BODY_BYTES = 32 * 1024 * 1024

_EXCERPT = 300
_QUOTA_CODES = frozenset({"insufficient_quota", "quota_exceeded", "billing_hard_limit_reached"})


def _as_timeout(timeout: httpx.Timeout | float) -> httpx.Timeout:
    if isinstance(timeout, httpx.Timeout):
        return timeout
    if not is_number(timeout) or not timeout > 0:
        raise ConfigError(f"timeout must be an httpx.Timeout or a positive number of seconds, got {timeout!r}")
    return httpx.Timeout(float(timeout))


def _deadline_of(timeout: httpx.Timeout) -> float:
    """The whole-request deadline of ``timeout``: the largest of its (set) values, in seconds."""
    values = [v for v in (timeout.connect, timeout.read, timeout.write, timeout.pool) if v is not None]
    return max(values) if values else math.inf


def _clamped(timeout: httpx.Timeout, remaining: float) -> httpx.Timeout:
    """``timeout`` with every phase cut to the ``remaining`` seconds of the deadline."""

    def cut(value: float | None) -> float:
        return max(0.001, remaining if value is None else min(value, remaining))

    return httpx.Timeout(
        connect=cut(timeout.connect), read=cut(timeout.read), write=cut(timeout.write), pool=cut(timeout.pool)
    )


class _DeadlinePassed(Exception):
    """The whole-request deadline passed while the body was still arriving."""


class _Body:
    """A response body read chunk by chunk, refused past ``MAX_BODY_BYTES`` or past the request's deadline."""

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline
        self.parts: list[bytes] = []
        self.size = 0

    def add(self, chunk: bytes) -> None:
        self.parts.append(chunk)
        self.size += len(chunk)
        if self.size > MAX_BODY_BYTES:
            raise _BodyTooLarge
        if time.monotonic() > self.deadline:
            raise _DeadlinePassed

    def bytes(self) -> bytes:
        return b"".join(self.parts)


class _BodyTooLarge(Exception):
    """The response body passed :data:`MAX_BODY_BYTES`."""


def _decode(body: bytes, response: httpx.Response) -> str:
    encoding = response.charset_encoding or "utf-8"
    try:
        return body.decode(encoding, errors="replace")
    except LookupError:
        return body.decode("utf-8", errors="replace")


def _check_base_url(base_url: str) -> str:
    if not isinstance(base_url, str) or not base_url.strip():
        raise ConfigError(f"base_url must be a non-empty URL such as 'http://127.0.0.1:8000/v1', got {base_url!r}")
    try:
        url = httpx.URL(base_url.strip())
    except (httpx.InvalidURL, TypeError, ValueError) as exc:
        raise ConfigError(f"base_url {base_url!r} is not a valid URL ({exc})") from None
    if url.scheme not in ("http", "https") or not url.host:
        raise ConfigError(f"base_url must start with http:// or https:// and name a host, got {base_url!r}")
    if url.userinfo:
        raise ConfigError(
            "base_url must not contain credentials (user:password@); put the key in an environment variable "
            "and pass its name as api_key_env"
        )
    if url.query or url.fragment:
        raise ConfigError(
            f"base_url must not have a query or fragment, got {base_url!r}; pass headers via extra_headers"
        )
    return str(url).rstrip("/")


def _excerpt(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= _EXCERPT else text[:_EXCERPT] + "..."


def _error_detail(body: Any) -> tuple[str, str]:
    """``(message, code)`` from an error body: OpenAI's ``{"error": {...}}`` or Ollama's ``{"error": "..."}``."""
    if not isinstance(body, Mapping):
        return "", ""
    error = body.get("error", body)
    if isinstance(error, str):
        return error, ""
    if not isinstance(error, Mapping):
        return "", ""
    message = error.get("message", "")
    codes = [str(error[k]) for k in ("code", "type") if error.get(k)]
    code = next((c for c in codes if c in _QUOTA_CODES), codes[0] if codes else "")
    return (message if isinstance(message, str) else str(message)), code


def _usage(values: Mapping[str, Any]) -> dict[str, int] | None:
    usage = {k: v for k, v in values.items() if is_int(v) and v >= 0}
    return usage or None


_Parsed = tuple[str, str, str, dict[str, int] | None, tuple[str, ...]]  # text, model, finish, usage, flags
_Received = tuple[httpx.Response, bytes]  # the (closed) streamed response and its whole body
