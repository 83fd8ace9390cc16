"""The configuration and the httpx clients of an HTTP backend: what its request path builds on."""

from __future__ import annotations

import asyncio
import os
import threading
from collections.abc import Mapping
from typing import TYPE_CHECKING, ClassVar

import httpx

from langqd._core._validate import check_int, is_int
from langqd.errors import ConfigError
from langqd.llm._http_wire import DEFAULT_MAX_ANSWER_CHARS, _as_timeout, _check_base_url, _deadline_of
from langqd.llm._redact import check_secret
from langqd.llm._retry import RetryPolicy
from langqd.llm.errors import LLMAuthError

if TYPE_CHECKING:
    from typing import Self

__all__: list[str] = []  # the one class, _HTTPClient, is the private base of the HTTP backends


class _HTTPClient:
    """The part of an HTTP backend that is not the request: checked settings, identity, httpx clients, key."""

    _kind: ClassVar[str] = "http"
    _path: ClassVar[str] = ""

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        api_key_env: str | None,
        timeout: httpx.Timeout | float,
        retry: RetryPolicy | None,
        client: httpx.Client | None,
        async_client: httpx.AsyncClient | None,
        extra_headers: Mapping[str, str] | None,
        default_seed: int,
        max_answer_chars: int = DEFAULT_MAX_ANSWER_CHARS,
    ) -> None:
        self._base_url = _check_base_url(base_url)
        if not is_int(max_answer_chars) or max_answer_chars < 1:
            raise ConfigError(f"max_answer_chars must be an int >= 1 (characters), got {max_answer_chars!r}")
        self._max_answer_chars = int(max_answer_chars)
        if not isinstance(model, str) or not model.strip():
            raise ConfigError(f"model must be a non-empty model name, got {model!r}")
        self._model = model
        if api_key_env is not None and (not isinstance(api_key_env, str) or not api_key_env.strip()):
            raise ConfigError(
                "api_key_env must name an environment variable (e.g. 'OPENAI_API_KEY'), or be None for a "
                "server without authentication"
            )
        self._api_key_env = api_key_env
        self._timeout = _as_timeout(timeout)
        self._deadline = _deadline_of(self._timeout)
        if retry is not None and not isinstance(retry, RetryPolicy):
            raise ConfigError(f"retry must be a RetryPolicy, got {type(retry).__name__}")
        self._retry = retry if retry is not None else RetryPolicy()
        if client is not None and not isinstance(client, httpx.Client):
            raise ConfigError(f"client must be an httpx.Client, got {type(client).__name__}")
        if async_client is not None and not isinstance(async_client, httpx.AsyncClient):
            raise ConfigError(f"async_client must be an httpx.AsyncClient, got {type(async_client).__name__}")
        headers = dict(extra_headers or {})
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in headers.items()):
            raise ConfigError("extra_headers must map header names (str) to values (str)")
        for name, value in headers.items():
            if any(not 0x20 <= ord(c) < 0x7F for c in name + value):
                raise ConfigError(
                    f"extra_headers[{name!r}] holds control characters or non-ASCII, which cannot be sent in an "
                    "HTTP header; remove them"
                    if name.isascii() and name.isprintable()
                    else "an extra_headers name holds control characters or non-ASCII; remove them"
                )
        if api_key_env is not None and any(k.lower() == "authorization" for k in headers):
            raise ConfigError(
                "extra_headers sets Authorization while api_key_env is set; drop one (the key goes in Authorization)"
            )
        self._extra_headers = headers
        check_int(default_seed, "default_seed")
        self._default_seed = default_seed
        self._user_client = client
        self._own_client: httpx.Client | None = None
        self._user_async_client = async_client
        self._own_async_client: httpx.AsyncClient | None = None
        self._async_loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._api_key()  # fail now, before any request, when the key variable is missing

    # -- identity ---------------------------------------------------------------------------------

    @property
    def name(self) -> str:
        """``"<kind>:<model>"``, e.g. ``"openai-compatible:gpt-4o-mini"`` (no URL, no secret)."""
        return f"{self._kind}:{self._model}"

    @property
    def model(self) -> str:
        """The model name sent with every request."""
        return self._model

    @property
    def base_url(self) -> str:
        """The server's base URL, without a trailing slash."""
        return self._base_url

    @property
    def url(self) -> str:
        """The endpoint requests are POSTed to."""
        return self._base_url + self._path

    @property
    def retry(self) -> RetryPolicy:
        """The retry policy."""
        return self._retry

    @property
    def timeout(self) -> httpx.Timeout:
        """The request timeouts."""
        return self._timeout

    @property
    def deadline_s(self) -> float:
        """The whole-request deadline in seconds: ``timeout`` when a number, else the largest of its values.

        One attempt (connect, send and every read of the answer together) never takes longer,
        give or take one read wait; a longer one raises :class:`~langqd.llm.LLMTimeout`.
        """
        return self._deadline

    @property
    def max_answer_chars(self) -> int:
        """The longest answer returned; longer ones are cut to it and flagged ``"truncated"``."""
        return self._max_answer_chars

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(base_url={self._base_url!r}, model={self._model!r}, "
            f"api_key_env={self._api_key_env!r})"
        )

    # -- clients ----------------------------------------------------------------------------------

    def _client(self) -> httpx.Client:
        if self._user_client is not None:
            return self._user_client
        with self._lock:
            if self._own_client is None:
                self._own_client = httpx.Client(timeout=self._timeout)
            return self._own_client

    def _async_client(self) -> httpx.AsyncClient:
        if self._user_async_client is not None:
            return self._user_async_client
        loop = asyncio.get_running_loop()
        with self._lock:
            if self._own_async_client is None or self._async_loop is not loop:
                # A client from another (finished) event loop cannot be reused; ``aclose`` releases ours.
                self._own_async_client = httpx.AsyncClient(timeout=self._timeout)
                self._async_loop = loop
            return self._own_async_client

    def close(self) -> None:
        """Close the HTTP client this backend created (never one passed in as ``client``)."""
        with self._lock:
            client, self._own_client = self._own_client, None
        if client is not None:
            client.close()

    async def aclose(self) -> None:
        """Close the async HTTP client this backend created (never one passed in as ``async_client``)."""
        with self._lock:
            client, self._own_async_client, self._async_loop = self._own_async_client, None, None
        if client is not None:
            await client.aclose()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()
        self.close()

    # -- the key and the headers ------------------------------------------------------------------

    def _api_key(self) -> str | None:
        if self._api_key_env is None:
            return None
        key = os.environ.get(self._api_key_env, "").strip()
        check_secret(key, self._api_key_env)  # a ConfigError naming the variable, never the key
        if not key:
            raise LLMAuthError(
                f"{type(self).__name__}: the environment variable {self._api_key_env} is not set or empty; "
                f"export {self._api_key_env}=<your API key>, or pass api_key_env=None for a local server "
                "without authentication"
            )
        return key

    def _headers(self, key: str | None) -> dict[str, str]:
        headers = {"Accept": "application/json", **self._extra_headers}
        if key is not None:
            headers["Authorization"] = f"Bearer {key}"
        return headers
