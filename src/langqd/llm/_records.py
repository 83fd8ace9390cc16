"""The records LLM backends exchange: chat messages, completion requests and completions.

A :class:`CompletionRequest` is immutable and JSON-canonical: :meth:`CompletionRequest.hash`
(sha256 of :meth:`CompletionRequest.canonical_json`) is the cache key of the describer.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, get_args

from langqd._core._validate import check_int, is_int, is_number
from langqd.errors import InputError

__all__ = ["ChatMessage", "Completion", "CompletionRequest", "MessageDict", "Role"]

Role = Literal["system", "user", "assistant"]
_ROLES: frozenset[str] = frozenset(get_args(Role))


def _dumps(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def _copy_json(value: Any) -> Any:
    """A deep copy of JSON-shaped data: dicts, lists and tuples are copied, anything else is kept.

    Many times faster than :func:`copy.deepcopy` on the nested contexts of describe requests;
    values that are not JSON stay as they are, for :func:`_dumps` to refuse.
    """
    if isinstance(value, Mapping):
        return {k: _copy_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy_json(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_copy_json(v) for v in value)
    return value


def _json_mapping(value: Any, what: str) -> dict[str, Any] | None:
    """A private deep copy of a JSON-serialisable mapping with string keys (or None)."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise InputError(f"{what} must be a mapping (a dict) or None, got {type(value).__name__}")
    out: dict[str, Any] = _copy_json(value)
    try:
        _dumps(out)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{what} must be JSON-serialisable with finite numbers ({exc}); "
            "convert numpy arrays with .tolist() and numpy scalars with float()/int()"
        ) from None
    if not all(isinstance(k, str) for k in out):
        raise InputError(f"{what} must have string keys, got {sorted(map(repr, out))}")
    return out


@dataclass(frozen=True, slots=True)
class ChatMessage:
    """One chat message: ``role`` is ``"system"``, ``"user"`` or ``"assistant"``; ``content`` is its text."""

    role: Role
    content: str

    def __post_init__(self) -> None:
        if self.role not in _ROLES:
            raise InputError(f"ChatMessage.role must be one of {sorted(_ROLES)}, got {self.role!r}")
        if not isinstance(self.content, str):
            raise InputError(f"ChatMessage.content must be a str, got {type(self.content).__name__}")

    def to_json(self) -> dict[str, str]:
        """``{"role": ..., "content": ...}``, the chat-API wire form."""
        return {"role": self.role, "content": self.content}

    @classmethod
    def from_json(cls, data: Mapping[str, Any], *, where: str = "message") -> ChatMessage:
        """A message from its OpenAI-style dict ``{"role": ..., "content": ...}``, checked strictly.

        Exactly the two keys are accepted: a dict with another key (``name``, ``tool_calls``,
        a typo) is refused rather than silently dropped, since the backends would not send it.
        ``where`` names the message in the :class:`~langqd.errors.InputError` (e.g.
        ``"CompletionRequest.messages[1]"``).
        """
        if not isinstance(data, Mapping):
            raise InputError(f"{where} must be a ChatMessage or a dict, got {type(data).__name__}")
        keys = set(data)
        missing = [k for k in ("role", "content") if k not in keys]
        if missing:
            raise InputError(
                f"{where} lacks {' and '.join(repr(k) for k in missing)}: an OpenAI-style message is "
                f"{{'role': 'system' | 'user' | 'assistant', 'content': '...'}}, got keys {sorted(map(str, keys))}"
            )
        extra = sorted(map(str, keys - {"role", "content"}))
        if extra:
            raise InputError(
                f"{where} has keys {extra} besides 'role' and 'content'; only text messages are supported, remove them"
            )
        role, content = data["role"], data["content"]
        if not isinstance(role, str) or role not in _ROLES:
            raise InputError(f"{where}: role must be one of {sorted(_ROLES)}, got {role!r}")
        if not isinstance(content, str):
            raise InputError(f"{where}: content must be a str, got {type(content).__name__}")
        return cls(role, content)  # type: ignore[arg-type]  # role checked against Role just above


#: An OpenAI-style chat message dict, ``{"role": "user", "content": "..."}``.
MessageDict = Mapping[str, str]


@dataclass(frozen=True, slots=True)
class CompletionRequest:
    """One chat completion to ask a backend for.

    * ``messages``: at least one :class:`ChatMessage` or OpenAI-style dict ``{"role": ...,
      "content": ...}`` (converted to a :class:`ChatMessage` and checked: an unknown role, a
      missing content or an extra key raises :class:`~langqd.errors.InputError`); a list is
      accepted and stored as a tuple of :class:`ChatMessage`.
    * ``temperature``: finite, ``>= 0``; 0 asks for greedy, repeatable decoding.
    * ``max_tokens``: the completion's token limit (``>= 1``); a completion cut at it raises
      :class:`~langqd.llm.LLMTruncated`.
    * ``seed``: the sampling seed (``None``: the backend's default seed).
    * ``response_schema``: a JSON schema the answer must follow (structured output), or ``None``.
    * ``context``: structured, JSON-serialisable data for offline backends (e.g. the facts a
      grammar backend verbalises). HTTP backends never send it, but it is part of
      :meth:`canonical_json` and therefore of the cache key.

    The two mappings are stored as private deep copies; treat them as read-only.
    """

    if TYPE_CHECKING:  # what the constructor takes (the generated __init__ normalises to a tuple of ChatMessage)

        def __init__(
            self,
            messages: Sequence[ChatMessage | MessageDict],
            temperature: float = 0.0,
            max_tokens: int = 256,
            seed: int | None = None,
            response_schema: Mapping[str, Any] | None = None,
            context: Mapping[str, Any] | None = None,
        ) -> None: ...

    messages: tuple[ChatMessage, ...]
    temperature: float = 0.0
    max_tokens: int = 256
    seed: int | None = None
    response_schema: Mapping[str, Any] | None = None
    context: Mapping[str, Any] | None = None
    _canonical: str = field(init=False, repr=False, compare=False, default="")

    def __post_init__(self) -> None:
        messages: Any = self.messages
        if isinstance(messages, ChatMessage) or not isinstance(messages, Sequence) or isinstance(messages, str):
            raise InputError("CompletionRequest.messages must be a tuple (or list) of ChatMessage or message dicts")
        messages = tuple(messages)
        if not messages:
            raise InputError("CompletionRequest.messages is empty: give at least one ChatMessage (role 'user')")
        converted = []
        for i, message in enumerate(messages):
            if isinstance(message, Mapping):
                message = ChatMessage.from_json(message, where=f"CompletionRequest.messages[{i}]")
            if not isinstance(message, ChatMessage):
                raise InputError(
                    f"CompletionRequest.messages[{i}] is a {type(message).__name__}; "
                    "wrap it as ChatMessage(role='user', content=...) or {'role': 'user', 'content': ...}"
                )
            converted.append(message)
        messages = tuple(converted)
        temperature = self.temperature
        if not is_number(temperature) or not math.isfinite(temperature):
            raise InputError(f"CompletionRequest.temperature must be a finite number, got {temperature!r}")
        if temperature < 0:
            raise InputError(f"CompletionRequest.temperature must be >= 0, got {temperature}")
        max_tokens = self.max_tokens
        check_int(max_tokens, "CompletionRequest.max_tokens", minimum=1, error=InputError)
        seed = self.seed
        if seed is not None and not is_int(seed):
            raise InputError(f"CompletionRequest.seed must be an int or None, got {seed!r}")
        object.__setattr__(self, "messages", messages)
        object.__setattr__(self, "temperature", float(temperature))
        object.__setattr__(self, "response_schema", _json_mapping(self.response_schema, "response_schema"))
        object.__setattr__(self, "context", _json_mapping(self.context, "context"))
        object.__setattr__(self, "_canonical", _dumps(self._fields()))

    @classmethod
    def from_prompt(
        cls,
        prompt: str,
        *,
        system: str | None = None,
        temperature: float = 0.0,
        max_tokens: int = 256,
        seed: int | None = None,
        response_schema: Mapping[str, Any] | None = None,
        context: Mapping[str, Any] | None = None,
    ) -> CompletionRequest:
        """A request of one user message, after an optional system message."""
        messages = ((ChatMessage("system", system),) if system is not None else ()) + (ChatMessage("user", prompt),)
        return cls(
            messages,
            temperature=temperature,
            max_tokens=max_tokens,
            seed=seed,
            response_schema=response_schema,
            context=context,
        )

    def _fields(self) -> dict[str, Any]:
        """Every field as JSON-ready data, sharing the stored mappings (for :meth:`canonical_json`)."""
        return {
            "messages": [m.to_json() for m in self.messages],
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
            "seed": self.seed,
            "response_schema": self.response_schema,
            "context": self.context,
        }

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict of every field (``context`` included), the mappings copied."""
        out = self._fields()
        out["response_schema"] = _copy_json(self.response_schema)
        out["context"] = _copy_json(self.context)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CompletionRequest:
        """The inverse of :meth:`to_json`."""
        try:
            messages = tuple(ChatMessage(m["role"], m["content"]) for m in data["messages"])
            return cls(
                messages,
                temperature=data.get("temperature", 0.0),
                max_tokens=data.get("max_tokens", 256),
                seed=data.get("seed"),
                response_schema=data.get("response_schema"),
                context=data.get("context"),
            )
        except (KeyError, TypeError) as exc:
            raise InputError(
                f"not a CompletionRequest JSON object ({exc!r}); expected the keys of CompletionRequest.to_json()"
            ) from None

    def canonical_json(self) -> str:
        """Compact JSON with sorted keys of every field (``context`` included): equal requests, equal strings."""
        return self._canonical

    def hash(self) -> str:
        """The sha256 hex digest of :meth:`canonical_json`: the cache key of this request."""
        return hashlib.sha256(self._canonical.encode("utf-8")).hexdigest()

    def __hash__(self) -> int:
        return hash(self._canonical)


@dataclass(frozen=True, slots=True)
class Completion:
    """What a backend answered.

    ``text`` is the completion, ``model`` the model that produced it (as the server reports
    it), ``finish_reason`` why it stopped (``"stop"``, ...), ``usage`` token counts with the
    OpenAI names (``prompt_tokens``, ``completion_tokens``, ``total_tokens``) when known,
    ``latency_s`` the wall time of the whole ``complete`` call (retries and back-off
    included) and ``attempts`` how many attempts it took. ``flags`` says what the backend
    changed in the answer before returning it: ``"truncated"`` (cut at its
    ``max_answer_chars``), ``"sanitised"`` (lone surrogates replaced by U+FFFD),
    ``"redacted"`` (the API key masked); empty for an answer returned as received.
    """

    text: str
    model: str
    finish_reason: str
    usage: Mapping[str, int] | None = None
    latency_s: float = 0.0
    attempts: int = 1
    flags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.text, str):
            raise InputError(f"Completion.text must be a str, got {type(self.text).__name__}")
        if not isinstance(self.model, str) or not isinstance(self.finish_reason, str):
            raise InputError("Completion.model and Completion.finish_reason must be str")
        if self.usage is not None:
            if not isinstance(self.usage, Mapping) or not all(
                isinstance(k, str) and is_int(v) for k, v in self.usage.items()
            ):
                raise InputError(f"Completion.usage must map str to int (token counts), got {self.usage!r}")
            object.__setattr__(self, "usage", dict(self.usage))
        check_int(self.attempts, "Completion.attempts", minimum=1, error=InputError)
        flags: Any = self.flags
        if isinstance(flags, str) or not isinstance(flags, Sequence) or not all(isinstance(f, str) for f in flags):
            raise InputError(f"Completion.flags must be a tuple of str, got {flags!r}")
        object.__setattr__(self, "flags", tuple(flags))
        latency: Any = self.latency_s
        if (
            isinstance(latency, bool)
            or not isinstance(latency, (int, float))
            or not math.isfinite(latency)
            or latency < 0
        ):
            raise InputError(f"Completion.latency_s must be finite and >= 0, got {self.latency_s!r}")
        object.__setattr__(self, "latency_s", float(self.latency_s))

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict of every field (``flags`` only when there are any)."""
        data: dict[str, Any] = {
            "text": self.text,
            "model": self.model,
            "finish_reason": self.finish_reason,
            "usage": None if self.usage is None else dict(self.usage),
            "latency_s": self.latency_s,
            "attempts": self.attempts,
        }
        if self.flags:
            data["flags"] = list(self.flags)
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Completion:
        """The inverse of :meth:`to_json`."""
        try:
            return cls(
                text=data["text"],
                model=data["model"],
                finish_reason=data["finish_reason"],
                usage=data.get("usage"),
                latency_s=data.get("latency_s", 0.0),
                attempts=data.get("attempts", 1),
                flags=tuple(data.get("flags", ())),
            )
        except (KeyError, TypeError) as exc:
            raise InputError(
                f"not a Completion JSON object ({exc!r}); expected the keys of Completion.to_json()"
            ) from None

    def __hash__(self) -> int:
        usage = None if self.usage is None else tuple(sorted(self.usage.items()))
        return hash((self.text, self.model, self.finish_reason, usage, self.latency_s, self.attempts, self.flags))
