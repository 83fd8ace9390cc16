"""The backend of a model served by Ollama, on its native ``POST /api/chat`` endpoint."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, ClassVar

import httpx

from langqd._core._validate import is_int
from langqd.errors import ConfigError
from langqd.llm._http import _HTTPBackend
from langqd.llm._http_wire import DEFAULT_MAX_ANSWER_CHARS, DEFAULT_OLLAMA_TIMEOUT
from langqd.llm._records import CompletionRequest
from langqd.llm._retry import RetryPolicy
from langqd.llm.errors import LLMResponseError

__all__ = ["OllamaBackend"]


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
