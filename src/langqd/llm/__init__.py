"""LLM backends and describer jobs (stage 4).

* :class:`ChatMessage`, :class:`CompletionRequest`, :class:`Completion`: the records backends
  exchange; :meth:`CompletionRequest.hash` is the cache key.
* :class:`LLMBackend` (and :class:`AsyncLLMBackend`): the extension point for backends.
* :class:`LLMError` and its subclasses: how a completion can fail, each saying how to fix it.
* :class:`OpenAICompatibleBackend` (OpenAI, vLLM, llama.cpp server, LM Studio) and
  :class:`OllamaBackend` (Ollama's native API): HTTP backends, retried per a :class:`RetryPolicy`.
* :func:`complete_many`: many requests concurrently, results in input order.
* :func:`check_backend`: the conformance check for new backends.
* :class:`TemplateBackend`: an offline, seeded grammar backend (no network, no key) with a
  held-out wording split (:func:`grammar`, :data:`PHRASES`, :func:`realise`).
* :func:`build_request`, :func:`system_prompt`, :data:`STYLES`: our prompts, one per style.
* :func:`describe`, :class:`DescribeConfig`, :class:`Description`: resumable describer jobs
  over an append-only results log; :func:`read_descriptions` reads one back.
* :class:`ResponseCache`, :class:`CachedBackend`: a request-hash cache (no request sent twice).
* :func:`export_batch`, :func:`import_batch`: jobs as OpenAI Batch API / ``vllm run-batch`` files.
* :class:`Validator`, :class:`HallucinationReport`: digits, data references, hallucinated places.
* :func:`paraphrase`: an optional LLM rewording pass, accepted only when it keeps the places in order.
"""

from langqd.llm._batch import BatchExport, export_batch, import_batch
from langqd.llm._cache import CachedBackend, ResponseCache
from langqd.llm._checks import check_backend
from langqd.llm._concurrency import complete_many
from langqd.llm._describer import (
    MAX_TOKENS_CAP,
    DescribeConfig,
    DescribeFailure,
    DescribeResult,
    DescribeStats,
    Description,
    describe,
    read_descriptions,
)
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
from langqd.llm._http import OllamaBackend, OpenAICompatibleBackend
from langqd.llm._offline import (
    DESCRIPTOR,
    PHRASES,
    SLOTS,
    WORDINGS,
    Grammar,
    Phrase,
    Realisation,
    TemplateBackend,
    grammar,
    realise,
)
from langqd.llm._paraphrase import ParaphraseRecord, ParaphraseResult, paraphrase
from langqd.llm._prompts import PROMPT_VERSION, STYLES, build_request, system_prompt, unambiguous_aliases
from langqd.llm._protocol import AsyncLLMBackend, LLMBackend
from langqd.llm._records import ChatMessage, Completion, CompletionRequest
from langqd.llm._retry import RetryPolicy
from langqd.llm._validator import OTHER_OBJECTS, HallucinationReport, Mention, ValidationResult, Validator

__all__ = [
    "DESCRIPTOR",
    "MAX_TOKENS_CAP",
    "OTHER_OBJECTS",
    "PHRASES",
    "PROMPT_VERSION",
    "SLOTS",
    "STYLES",
    "WORDINGS",
    "AsyncLLMBackend",
    "BatchExport",
    "CachedBackend",
    "ChatMessage",
    "Completion",
    "CompletionRequest",
    "DescribeConfig",
    "DescribeFailure",
    "DescribeResult",
    "DescribeStats",
    "Description",
    "Grammar",
    "HallucinationReport",
    "LLMAuthError",
    "LLMBackend",
    "LLMBadRequest",
    "LLMConnectionError",
    "LLMError",
    "LLMMalformedResponse",
    "LLMQuotaExceeded",
    "LLMRateLimited",
    "LLMResponseError",
    "LLMServerError",
    "LLMTimeout",
    "LLMTruncated",
    "Mention",
    "OllamaBackend",
    "OpenAICompatibleBackend",
    "ParaphraseRecord",
    "ParaphraseResult",
    "Phrase",
    "Realisation",
    "ResponseCache",
    "RetryPolicy",
    "TemplateBackend",
    "ValidationResult",
    "Validator",
    "build_request",
    "check_backend",
    "complete_many",
    "describe",
    "export_batch",
    "grammar",
    "import_batch",
    "paraphrase",
    "read_descriptions",
    "realise",
    "system_prompt",
    "unambiguous_aliases",
]
