"""HTTP backends: any OpenAI-compatible ``/chat/completions`` server, and Ollama's native ``/api/chat``.

Both share one request path: the payload always carries ``temperature`` and ``seed``
explicitly, transport failures and HTTP statuses become :class:`~langqd.llm.LLMError`
subclasses (an HTTP 200 body that is not JSON, e.g. cut off, is a retryable
:class:`~langqd.llm.LLMMalformedResponse`), transient ones are retried by
:func:`langqd.llm._retry.retry_call`, and the API key (read from an environment variable
whose *name* is configured) goes only into the ``Authorization`` header: it is never stored
on the backend, shown in its repr, logged, or part of an error message or answer (every
message and answer passes through :func:`langqd.llm._redact.redact`, which masks the key in
every form it can take); a key holding control characters or non-ASCII is refused up front
with a :class:`~langqd.errors.ConfigError`.

Hostile servers: the request ``timeout`` is also a deadline for the *whole* request
(connect, send and every read of the body together, so a server dripping one byte a second
fails with :class:`~langqd.llm.LLMTimeout` at about the deadline, retried like any timeout);
bodies larger than :data:`MAX_BODY_BYTES` are refused; answers are cut at
``max_answer_chars``, lone surrogates replaced by U+FFFD and an echoed key masked, each
flagged in :attr:`Completion.flags <langqd.llm.Completion.flags>` (``"truncated"``,
``"sanitised"``, ``"redacted"``).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, ClassVar, Literal, NoReturn

import httpx

from langqd._core._validate import check_int, is_int, is_number
from langqd.errors import ConfigError
from langqd.llm._errors import (
    LLMAuthError,
    LLMBadRequest,
    LLMConnectionError,
    LLMError,
    LLMMalformedResponse,
    LLMQuotaExceeded,
    LLMRateLimited,
    LLMResponseError,
    LLMServerError,
    LLMTimeout,
    LLMTruncated,
)
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm._redact import check_secret, redact, sanitise_text
from langqd.llm._retry import RetryPolicy, aretry_call, parse_retry_after, retry_call

if TYPE_CHECKING:
    from typing import Self

__all__ = [
    "DEFAULT_MAX_ANSWER_CHARS",
    "DEFAULT_OLLAMA_TIMEOUT",
    "DEFAULT_TIMEOUT",
    "MAX_BODY_BYTES",
    "OllamaBackend",
    "OpenAICompatibleBackend",
]

DEFAULT_TIMEOUT = httpx.Timeout(connect=10.0, read=120.0, write=30.0, pool=10.0)
"""Default timeouts of :class:`OpenAICompatibleBackend` (seconds; ``read`` bounds each wait for bytes)."""

DEFAULT_OLLAMA_TIMEOUT = httpx.Timeout(connect=10.0, read=300.0, write=30.0, pool=10.0)
"""Default timeouts of :class:`OllamaBackend`: a longer read, since Ollama may first load the model."""

#: The longest answer (characters) a backend returns by default: longer ones are cut and flagged ``"truncated"``.
DEFAULT_MAX_ANSWER_CHARS = 20_000

#: The largest response body (bytes, after content decoding) read from a server; larger ones are refused.
MAX_BODY_BYTES = 32 * 1024 * 1024

_PROBE_TIMEOUT = 5.0  # seconds probe() waits for the server: a live one lists its models at once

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


class _HTTPBackend:
    """What the two HTTP backends share: configuration, clients, the retried request, error mapping."""

    _kind: ClassVar[str] = "http"
    _path: ClassVar[str] = ""
    _models_path: ClassVar[str] = ""  # the cheap GET that lists the served models (the probe's endpoint)
    _models_field: ClassVar[tuple[str, str]] = ("", "")  # (list key, name key) of that answer
    _pull_hint: ClassVar[str] = "pick one of them"  # what to do when the model is not listed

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

    # -- the request ------------------------------------------------------------------------------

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

    def _payload(self, request: CompletionRequest) -> dict[str, Any]:
        raise NotImplementedError

    def _parse(self, body: Any, request: CompletionRequest) -> tuple[str, str, str, dict[str, int] | None]:
        """``(text, model, finish_reason, usage)`` from a successful response body."""
        raise NotImplementedError

    def _not_found_hint(self) -> str:
        return f"check base_url ({self._base_url}) and the model name ({self._model!r})"

    def _seed(self, request: CompletionRequest) -> int:
        return request.seed if request.seed is not None else self._default_seed

    def _check_request(self, request: object) -> CompletionRequest:
        if not isinstance(request, CompletionRequest):
            raise LLMBadRequest(
                f"{self.name}: complete() needs a langqd.llm.CompletionRequest, got {type(request).__name__}; "
                "build one with CompletionRequest.from_prompt(...)"
            )
        return request

    @staticmethod
    def _scrub(text: str, key: str | None) -> str:
        """``text`` with the key masked in every form (:func:`~langqd.llm._redact.redact`) and no lone surrogates."""
        return sanitise_text(redact(text, key))[0]

    def _clean_error(self, error: LLMError, key: str | None) -> None:
        """Mask the key in an error's message, whatever path built it (the one exit of every error)."""
        error.args = tuple(self._scrub(a, key) if isinstance(a, str) else a for a in error.args)

    @contextmanager
    def _transport_errors(self, key: str | None) -> Iterator[None]:
        try:
            yield
        except (httpx.TimeoutException, _DeadlinePassed, TimeoutError) as exc:
            t = self._timeout
            what = (
                "the whole-request deadline passed"
                if not isinstance(exc, httpx.TimeoutException)
                else (type(exc).__name__)
            )
            raise LLMTimeout(
                f"{self.name}: {what} on POST {self.url} (deadline {self._deadline:g} s; timeouts: "
                f"connect={t.connect}, read={t.read}, write={t.write}, pool={t.pool} s); the server may be "
                "overloaded, slow to load the model or sending its answer too slowly: pass a larger timeout "
                "or check the server"
            ) from None
        except _BodyTooLarge:
            raise LLMResponseError(
                f"{self.name}: the answer of {self.url} is larger than {MAX_BODY_BYTES} bytes; "
                "check that base_url points at the API and ask for a shorter answer"
            ) from None
        except httpx.TransportError as exc:
            detail = self._scrub(str(exc) or type(exc).__name__, key)
            raise LLMConnectionError(
                f"{self.name}: cannot talk to {self.url} ({detail}); check that the server is running and "
                "that base_url is right"
            ) from None
        except httpx.HTTPError as exc:  # decoding errors, too many redirects: not transient
            detail = self._scrub(str(exc) or type(exc).__name__, key)
            raise LLMResponseError(f"{self.name}: cannot read the answer of {self.url} ({detail})") from None

    def _raise_status(
        self, response: httpx.Response, status: int, body: Any, text: str, key: str | None = None
    ) -> NoReturn:
        message, code = _error_detail(body)
        detail = _excerpt(self._scrub(message, key) or text) or response.reason_phrase
        where = f"{self.name}: POST {self.url} answered HTTP {status}: {detail}"
        retry_after = parse_retry_after(
            response.headers.get("retry-after"), milliseconds=response.headers.get("retry-after-ms")
        )
        if status in (401, 403):
            how = (
                f"check that {self._api_key_env} holds a valid key with access to {self._model!r}"
                if self._api_key_env
                else "the server wants a key: pass api_key_env='NAME_OF_THE_VARIABLE_HOLDING_IT'"
            )
            raise LLMAuthError(f"{where}; {how}", status=status)
        if status == 429 or code in _QUOTA_CODES:
            if code in _QUOTA_CODES:
                raise LLMQuotaExceeded(
                    f"{where}; the account's quota is used up ({code}): add credit or raise the limit, "
                    "then run again (not retried)",
                    status=status,
                )
            raise LLMRateLimited(
                f"{where}; rate limited: lower complete_many(concurrency=...) or raise the account's rate limit",
                status=status,
                retry_after=retry_after,
            )
        if status == 408:
            raise LLMTimeout(f"{where}; the server timed out the request", status=status, retry_after=retry_after)
        if status == 409 or status >= 500:
            raise LLMServerError(
                f"{where}; a server-side failure: check the server's logs if it persists",
                status=status,
                retry_after=retry_after,
            )
        if 300 <= status < 400:
            location = response.headers.get("location", "?")
            raise LLMBadRequest(f"{where}; redirected to {location}: set base_url to the final address", status=status)
        if status == 404:
            raise LLMBadRequest(f"{where}; {self._not_found_hint()}", status=status)
        raise LLMBadRequest(
            f"{where}; the server rejected the request: check the model name, max_tokens and response_schema",
            status=status,
        )

    def _build(self, parsed: _Parsed, attempts: int, started: float) -> Completion:
        text, model, finish_reason, usage, flags = parsed
        return Completion(
            text=text,
            model=model,
            finish_reason=finish_reason,
            usage=usage,
            latency_s=time.perf_counter() - started,
            attempts=attempts,
            flags=flags,
        )

    def _answer(self, content: str, key: str | None) -> tuple[str, tuple[str, ...]]:
        """The answer as returned: lone surrogates replaced, the key masked, cut at ``max_answer_chars``; flags."""
        flags: list[str] = []
        content, sanitised = sanitise_text(content)
        if sanitised:
            flags.append("sanitised")
        # cut with room for a key straddling the limit before masking, so a huge answer is masked fast
        room = self._max_answer_chars + 4 * len(key or "") + 64
        cut = content[:room]
        masked = redact(cut, key)
        if masked != cut:
            flags.append("redacted")
        if len(masked) > self._max_answer_chars:
            masked = masked[: self._max_answer_chars]
            flags.append("truncated")
        return masked, tuple(flags)

    def _read_body(self, chunks: Iterator[bytes], deadline: float) -> bytes:
        body = _Body(deadline)
        for chunk in chunks:
            body.add(chunk)
        return body.bytes()

    def _post(self, client: httpx.Client, payload: Any, headers: dict[str, str], key: str | None) -> _Received:
        """One POST under the whole-request deadline: ``(response, body)``; transport errors mapped.

        httpx bounds each read, not the request: a server dripping its status line or headers
        one byte at a time would outlast any ``timeout``. So with a finite deadline the request
        runs in a daemon thread and the caller waits for it until the deadline only; a request
        still running then is abandoned (its thread ends when the server or a read timeout
        ends it) and the call raises :class:`~langqd.llm.LLMTimeout`.
        """
        deadline = time.monotonic() + self._deadline
        timeout = _clamped(self._timeout, self._deadline)

        def send() -> _Received:
            with client.stream("POST", self.url, json=payload, headers=headers, timeout=timeout) as response:
                body = self._read_body(response.iter_bytes(), deadline)
            return response, body

        with self._transport_errors(key):
            if math.isinf(self._deadline):
                return send()
            outcome: dict[str, Any] = {}
            finished = threading.Event()

            def work() -> None:
                try:
                    outcome["value"] = send()
                except BaseException as exc:  # handed to the caller's thread, mapped there
                    outcome["error"] = exc
                finally:
                    finished.set()

            threading.Thread(target=work, name="langqd-llm-request", daemon=True).start()
            if not finished.wait(max(0.0, deadline - time.monotonic()) + 0.05):
                raise _DeadlinePassed
            if "error" in outcome:
                raise outcome["error"]
            received: _Received = outcome["value"]
            return received

    async def _apost(
        self, client: httpx.AsyncClient, payload: Any, headers: dict[str, str], key: str | None
    ) -> _Received:
        """The coroutine version of :meth:`_post` (the deadline also cancels a stalled connect or header read)."""
        deadline = time.monotonic() + self._deadline
        with self._transport_errors(key):
            timeout = _clamped(self._timeout, self._deadline)
            async with asyncio.timeout(None if math.isinf(self._deadline) else self._deadline):
                async with client.stream("POST", self.url, json=payload, headers=headers, timeout=timeout) as response:
                    body = _Body(deadline)
                    async for chunk in response.aiter_bytes():
                        body.add(chunk)
        return response, body.bytes()

    def _attempt(self, received: _Received, request: CompletionRequest, key: str | None) -> _Parsed:
        response, raw = received
        status = response.status_code
        # A 2xx answer is redacted (and flagged) by _answer; what goes into a message is scrubbed before it
        # is cut to an excerpt (so no key is cut in half), and every message again on its way out.
        text = _decode(raw, response)
        if not 200 <= status < 300:
            text = self._scrub(text, key)
            try:
                body: Any = json.loads(text) if text.strip() else None
            except ValueError:
                body = None
            self._raise_status(response, status, body, text, key)
        try:
            body = json.loads(text)
        except ValueError:
            body = None
        if not isinstance(body, Mapping):
            # A cut body (an overloaded server or proxy dropped the end) is transient: retried like a 5xx.
            raise LLMMalformedResponse(
                f"{self.name}: the server answered HTTP {status} with a body that is not a JSON object "
                f"({len(text)} characters: {_excerpt(self._scrub(text, key))!r}); if it persists, check that "
                "base_url points at the API, not a web page or proxy",
                status=status,
            )
        if body.get("error"):
            message, _code = _error_detail(body)
            raise LLMResponseError(
                f"{self.name}: the server answered HTTP {status} with an error: "
                f"{_excerpt(self._scrub(message or text, key))}"
            )
        try:
            content, model, finish, usage = self._parse(body, request)
        except LLMError:
            raise
        except (KeyError, IndexError, TypeError, AttributeError, ValueError) as exc:
            raise LLMResponseError(
                f"{self.name}: the response lacks the fields of the {self._kind} wire format ({exc!r}): "
                f"{_excerpt(self._scrub(text, key))!r}; check that base_url points at a {self._kind} server"
            ) from None
        if finish == "length":
            raise LLMTruncated(
                f"{self.name}: the completion stopped at max_tokens={request.max_tokens} (finish reason 'length'); "
                "raise CompletionRequest.max_tokens or ask for a shorter answer"
            )
        answer, flags = self._answer(content, key)
        return answer, self._scrub(model, key)[:200], self._scrub(finish, key)[:200], usage, flags

    def complete(self, request: CompletionRequest) -> Completion:
        """One completion for ``request``, retried per the backend's :class:`RetryPolicy`.

        Raises only :class:`~langqd.llm.LLMError` subclasses; ``Completion.attempts`` says how
        many attempts it took and ``latency_s`` includes retries.
        """
        started = time.perf_counter()
        request = self._check_request(request)
        key = self._api_key()
        payload = self._payload(request)
        headers = self._headers(key)
        client = self._client()

        def attempt() -> _Parsed:
            return self._attempt(self._post(client, payload, headers, key), request, key)

        try:
            parsed, attempts = retry_call(attempt, self._retry, what=self.name, key=request.hash())
        except LLMError as error:
            self._clean_error(error, key)
            raise
        return self._build(parsed, attempts, started)

    async def acomplete(self, request: CompletionRequest) -> Completion:
        """The coroutine version of :meth:`complete` (on an ``httpx.AsyncClient`` bound to the running loop).

        The backend keeps that client between calls; ``await backend.aclose()`` before the
        event loop ends (:func:`~langqd.llm.complete_many` does this for you).
        """
        started = time.perf_counter()
        request = self._check_request(request)
        key = self._api_key()
        payload = self._payload(request)
        headers = self._headers(key)
        client = self._async_client()

        async def attempt() -> _Parsed:
            return self._attempt(await self._apost(client, payload, headers, key), request, key)

        try:
            parsed, attempts = await aretry_call(attempt, self._retry, what=self.name, key=request.hash())
        except LLMError as error:
            self._clean_error(error, key)
            raise
        return self._build(parsed, attempts, started)

    # -- the probe --------------------------------------------------------------------------------

    def probe(self, *, timeout: float = _PROBE_TIMEOUT) -> None:
        """Check that the server answers, takes the key and serves the model, before any job starts.

        One cheap ``GET`` of the server's model list (``{base_url}/models`` for an
        OpenAI-compatible server, ``{base_url}/api/tags`` for Ollama) with this backend's own
        headers, not retried and waiting at most ``timeout`` seconds. Raises
        :class:`~langqd.llm.LLMAuthError` for a missing key variable or a refused key
        (401/403), :class:`~langqd.llm.LLMConnectionError` for an unreachable server and
        :class:`~langqd.llm.LLMBadRequest` when the server lists its models and ``model`` is
        not among them (a tag such as ``llama3:latest`` also matches ``llama3``). Any other
        answer (a 404 from a server without a model list, say) counts as a live server.
        """
        key = self._api_key()
        try:
            self._probe(key, timeout)
        except LLMError as error:
            self._clean_error(error, key)
            raise

    def _probe(self, key: str | None, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        try:
            limits = _clamped(httpx.Timeout(timeout), timeout)
            url = self._base_url + self._models_path
            with self._client().stream("GET", url, headers=self._headers(key), timeout=limits) as response:
                raw = self._read_body(response.iter_bytes(), deadline)
        except (httpx.TimeoutException, _DeadlinePassed, _BodyTooLarge):
            raise LLMConnectionError(
                f"the {self._kind} server at {self._base_url} did not answer {self._models_path} within "
                f"{timeout:g} s; check the server, or fix base_url"
            ) from None
        except httpx.TransportError as exc:
            detail = self._scrub(f"{type(exc).__name__}: {exc}", key)
            raise LLMConnectionError(
                f"cannot reach the {self._kind} server at {self._base_url} ({detail}); "
                "start the server, or fix base_url"
            ) from None
        status = response.status_code
        if status in (401, 403):
            where = f"the key in {self._api_key_env}" if self._api_key_env else "requests without a key"
            raise LLMAuthError(
                f"the server at {self._base_url} refused {where} (HTTP {status}); "
                "check the key, or set api_key_env to the variable that holds it",
                status=status,
            )
        if status != 200:
            return
        try:
            listed = self._listed_models(json.loads(_decode(raw, response)))
        except ValueError:
            listed = []
        names = {m for name in listed for m in (name, name.split(":")[0])}
        if listed and self._model not in names:
            raise LLMBadRequest(
                f"the server at {self._base_url} does not serve model {self._model!r}; it lists "
                f"{sorted(listed)[:10]}: {self._pull_hint.format(model=self._model)}, or fix model",
                status=status,
            )

    def _listed_models(self, body: Any) -> list[str]:
        """The model names in the answer of :attr:`_models_path` (empty when it has none)."""
        items_key, name_key = self._models_field
        items = body.get(items_key) if isinstance(body, dict) else None
        if not isinstance(items, list):
            return []
        return [str(item[name_key]) for item in items if isinstance(item, dict) and name_key in item]


def _schema_name(schema: Mapping[str, Any]) -> str:
    title = schema.get("title")
    name = re.sub(r"[^A-Za-z0-9_-]", "_", title)[:64] if isinstance(title, str) and title else ""
    return name or "response"


class OpenAICompatibleBackend(_HTTPBackend):
    """A chat model behind an OpenAI-compatible ``POST {base_url}/chat/completions`` endpoint.

    Works with OpenAI (``base_url="https://api.openai.com/v1"``), vLLM
    (``"http://127.0.0.1:8000/v1"``), the llama.cpp server (``"http://127.0.0.1:8080/v1"``)
    and LM Studio (``"http://127.0.0.1:1234/v1"``); local servers usually want
    ``api_key_env=None``.

    Every request sends ``model``, ``messages``, ``temperature``, ``seed`` (the request's, or
    ``default_seed``) and the token limit (``max_tokens``, or ``max_completion_tokens`` for
    models that want that field), never ``request.context``. When the request has a
    ``response_schema``, ``structured_output`` decides the ``response_format``:
    ``"json_schema"`` sends ``{"type": "json_schema", "json_schema": {"name": ..., "schema":
    ..., "strict": true}}`` (OpenAI, vLLM, llama.cpp, LM Studio), ``"json_object"`` sends
    ``{"type": "json_object"}`` (servers without schema support; put the schema in the prompt),
    ``"none"`` sends nothing. The answer is ``choices[0].message.content``; a finish reason of
    ``"length"`` raises :class:`~langqd.llm.LLMTruncated`.

    The API key is read from the environment variable named ``api_key_env`` (checked at
    construction, so a missing key fails before any request) and sent only as
    ``Authorization: Bearer ...``. ``client`` / ``async_client`` may be your own httpx
    clients (never closed by the backend); otherwise the backend makes its own:
    ``close()`` (or a ``with`` block) releases them.

    ``timeout`` is also the whole-request deadline (:attr:`deadline_s`); answers longer than
    ``max_answer_chars`` (default 20 000) are cut and flagged ``"truncated"`` in
    :attr:`Completion.flags <langqd.llm.Completion.flags>`.
    """

    _kind: ClassVar[str] = "openai-compatible"
    _path: ClassVar[str] = "/chat/completions"
    _models_path: ClassVar[str] = "/models"
    _models_field: ClassVar[tuple[str, str]] = ("data", "id")

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        api_key_env: str | None = "OPENAI_API_KEY",
        timeout: httpx.Timeout | float = DEFAULT_TIMEOUT,
        retry: RetryPolicy | None = None,
        client: httpx.Client | None = None,
        async_client: httpx.AsyncClient | None = None,
        extra_headers: Mapping[str, str] | None = None,
        structured_output: Literal["json_schema", "json_object", "none"] = "json_schema",
        max_tokens_field: Literal["max_tokens", "max_completion_tokens"] = "max_tokens",
        default_seed: int = 0,
        max_answer_chars: int = DEFAULT_MAX_ANSWER_CHARS,
    ) -> None:
        if structured_output not in ("json_schema", "json_object", "none"):
            raise ConfigError(
                f"structured_output must be 'json_schema', 'json_object' or 'none', got {structured_output!r}"
            )
        if max_tokens_field not in ("max_tokens", "max_completion_tokens"):
            raise ConfigError(
                f"max_tokens_field must be 'max_tokens' or 'max_completion_tokens', got {max_tokens_field!r}"
            )
        self._structured_output = structured_output
        self._max_tokens_field = max_tokens_field
        super().__init__(
            base_url,
            model,
            api_key_env=api_key_env,
            timeout=timeout,
            retry=retry,
            client=client,
            async_client=async_client,
            extra_headers=extra_headers,
            default_seed=default_seed,
            max_answer_chars=max_answer_chars,
        )

    def _payload(self, request: CompletionRequest) -> dict[str, Any]:
        payload: dict[str, Any] = {
            "model": self._model,
            "messages": [m.to_json() for m in request.messages],
            "temperature": request.temperature,
            "seed": self._seed(request),
            self._max_tokens_field: request.max_tokens,
            "stream": False,
        }
        schema = request.response_schema
        if schema is not None and self._structured_output == "json_schema":
            payload["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": _schema_name(schema), "schema": dict(schema), "strict": True},
            }
        elif schema is not None and self._structured_output == "json_object":
            payload["response_format"] = {"type": "json_object"}
        return payload

    def _parse(self, body: Any, request: CompletionRequest) -> tuple[str, str, str, dict[str, int] | None]:
        choice = body["choices"][0]
        message = choice["message"]
        content = message.get("content")
        if content is None:
            refusal = message.get("refusal")
            if refusal:
                raise LLMResponseError(f"{self.name}: the model refused: {_excerpt(str(refusal))}")
            raise LLMResponseError(
                f"{self.name}: choices[0].message.content is null (finish reason {choice.get('finish_reason')!r}); "
                "the model answered with something other than text"
            )
        if not isinstance(content, str):
            raise TypeError(f"choices[0].message.content is a {type(content).__name__}, not a string")
        finish = choice.get("finish_reason")
        usage = body.get("usage")
        model = body.get("model")
        return (
            content,
            model if isinstance(model, str) and model else self._model,
            finish if isinstance(finish, str) and finish else "stop",
            _usage(usage) if isinstance(usage, Mapping) else None,
        )

    def _not_found_hint(self) -> str:
        return (
            f"check base_url ({self._base_url}: OpenAI-compatible servers usually end in /v1) and that the "
            f"server serves the model {self._model!r}"
        )


class OllamaBackend(_HTTPBackend):
    """A model served by Ollama, on its native ``POST {base_url}/api/chat`` endpoint.

    Native rather than Ollama's OpenAI-compatible ``/v1`` shim because the shim cannot set
    the context length: Ollama then uses its small default ``num_ctx`` and silently cuts long
    prompts from the front, so the model never sees the instructions. Here every request sets
    ``options = {temperature, seed, num_ctx, num_predict}`` (``num_predict`` is the request's
    ``max_tokens``; ``extra_options`` adds other Ollama options), ``stream: false``, and
    ``format`` = the request's ``response_schema`` (Ollama's structured outputs) when it has
    one. The answer is ``message.content``; ``done_reason == "length"`` raises
    :class:`~langqd.llm.LLMTruncated`; ``prompt_eval_count`` / ``eval_count`` become
    ``usage`` (``prompt_tokens`` / ``completion_tokens``). A local Ollama needs no key
    (``api_key_env=None``, the default); ``keep_alive`` (e.g. ``"10m"``) is sent when given.
    ``timeout`` is also the whole-request deadline and ``max_answer_chars`` the longest
    answer returned, as for :class:`OpenAICompatibleBackend`.
    """

    _kind: ClassVar[str] = "ollama"
    _path: ClassVar[str] = "/api/chat"
    _models_path: ClassVar[str] = "/api/tags"
    _models_field: ClassVar[tuple[str, str]] = ("models", "name")
    _pull_hint: ClassVar[str] = "ollama pull {model}"

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:11434",
        model: str = "",
        *,
        num_ctx: int = 8192,
        api_key_env: str | None = None,
        timeout: httpx.Timeout | float = DEFAULT_OLLAMA_TIMEOUT,
        retry: RetryPolicy | None = None,
        client: httpx.Client | None = None,
        async_client: httpx.AsyncClient | None = None,
        extra_headers: Mapping[str, str] | None = None,
        extra_options: Mapping[str, Any] | None = None,
        keep_alive: str | None = None,
        default_seed: int = 0,
        max_answer_chars: int = DEFAULT_MAX_ANSWER_CHARS,
    ) -> None:
        if not is_int(num_ctx) or num_ctx < 1:
            raise ConfigError(f"num_ctx must be an int >= 1 (tokens of context), got {num_ctx!r}")
        options = dict(extra_options or {})
        reserved = sorted(set(options) & {"temperature", "seed", "num_ctx", "num_predict"})
        if reserved:
            raise ConfigError(
                f"extra_options must not set {reserved}: temperature, seed and num_predict come from each "
                "CompletionRequest and num_ctx from num_ctx="
            )
        try:
            json.dumps(options)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"extra_options must be JSON-serialisable ({exc})") from None
        self._num_ctx = num_ctx
        self._extra_options = options
        self._keep_alive = keep_alive
        super().__init__(
            base_url,
            model,
            api_key_env=api_key_env,
            timeout=timeout,
            retry=retry,
            client=client,
            async_client=async_client,
            extra_headers=extra_headers,
            default_seed=default_seed,
            max_answer_chars=max_answer_chars,
        )

    @property
    def num_ctx(self) -> int:
        """The context length (tokens) sent with every request."""
        return self._num_ctx

    def _payload(self, request: CompletionRequest) -> dict[str, Any]:
        payload: dict[str, Any] = {
            "model": self._model,
            "messages": [m.to_json() for m in request.messages],
            "stream": False,
            "options": {
                **self._extra_options,
                "temperature": request.temperature,
                "seed": self._seed(request),
                "num_ctx": self._num_ctx,
                "num_predict": request.max_tokens,
            },
        }
        if request.response_schema is not None:
            payload["format"] = dict(request.response_schema)
        if self._keep_alive is not None:
            payload["keep_alive"] = self._keep_alive
        return payload

    def _parse(self, body: Any, request: CompletionRequest) -> tuple[str, str, str, dict[str, int] | None]:
        content = body["message"]["content"]
        if not isinstance(content, str):
            raise TypeError(f"message.content is a {type(content).__name__}, not a string")
        if body.get("done") is False:
            raise LLMResponseError(f"{self.name}: Ollama answered with done=false although stream=false was sent")
        reason = body.get("done_reason")
        usage: dict[str, int] = {}
        prompt, completion = body.get("prompt_eval_count"), body.get("eval_count")
        if is_int(prompt):
            usage["prompt_tokens"] = prompt
        if is_int(completion):
            usage["completion_tokens"] = completion
        if len(usage) == 2:
            usage["total_tokens"] = usage["prompt_tokens"] + usage["completion_tokens"]
        model = body.get("model")
        return (
            content,
            model if isinstance(model, str) and model else self._model,
            reason if isinstance(reason, str) and reason else "stop",
            usage or None,
        )

    def _not_found_hint(self) -> str:
        return f"is the model pulled? run `ollama pull {self._model}` (and check base_url={self._base_url})"
