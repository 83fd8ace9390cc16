"""The backend of any OpenAI-compatible ``POST /chat/completions`` server (OpenAI, vLLM, llama.cpp, LM Studio)."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import httpx

from langqd.errors import ConfigError
from langqd.llm._http import _HTTPBackend
from langqd.llm._http_wire import DEFAULT_MAX_ANSWER_CHARS, DEFAULT_TIMEOUT, _excerpt, _usage
from langqd.llm._records import CompletionRequest
from langqd.llm._retry import RetryPolicy
from langqd.llm.errors import LLMResponseError

__all__ = ["OpenAICompatibleBackend"]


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
