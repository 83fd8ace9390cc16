"""The request path the HTTP backends share (OpenAI-compatible in ``_openai``, Ollama's ``/api/chat`` in ``_ollama``).

On it, the payload always carries ``temperature`` and ``seed`` explicitly, transport failures
and HTTP statuses become :class:`~langqd.llm.LLMError` subclasses (an HTTP 200 body that is not
JSON, e.g. cut off, is a retryable :class:`~langqd.llm.LLMMalformedResponse`), transient ones
are retried by :func:`langqd.llm._retry.retry_call`, and the API key (read from an environment
variable whose *name* is configured) goes only into the ``Authorization`` header: it is never
stored on the backend, shown in its repr, logged, or part of an error message or answer (every
message and answer passes through :func:`langqd.llm._redact.redact`, which masks the key in
every form it can take); a key holding control characters or non-ASCII is refused up front with
a :class:`~langqd.errors.ConfigError`.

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
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any, ClassVar, NoReturn

import httpx

from langqd.llm._http_client import _HTTPClient
from langqd.llm._http_wire import (
    _QUOTA_CODES,
    MAX_BODY_BYTES,
    _Body,
    _BodyTooLarge,
    _clamped,
    _DeadlinePassed,
    _decode,
    _error_detail,
    _excerpt,
    _Parsed,
    _Received,
)
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm._redact import redact, sanitise_text
from langqd.llm._retry import aretry_call, parse_retry_after, retry_call
from langqd.llm.errors import (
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

__all__: list[str] = []  # the one class, _HTTPBackend, is the private base of the HTTP backends

_PROBE_TIMEOUT = 5.0  # seconds probe() waits for the server: a live one lists its models at once


class _HTTPBackend(_HTTPClient):
    """What the two HTTP backends share: the retried request, error mapping and the probe (on :class:`_HTTPClient`)."""

    _models_path: ClassVar[str] = ""  # the cheap GET that lists the served models (the probe's endpoint)
    _models_field: ClassVar[tuple[str, str]] = ("", "")  # (list key, name key) of that answer
    _pull_hint: ClassVar[str] = "pick one of them"  # what to do when the model is not listed

    # -- the request ------------------------------------------------------------------------------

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
