"""LLM backends and describer jobs (stage 4).

The names here are what a script that describes a repertoire writes; the rest lives in public
submodules:

* :mod:`langqd.llm.errors`: :class:`LLMError` and its subclasses, one per way a completion can
  fail, each saying how to fix it (what a new backend raises).
* :mod:`langqd.llm.offline`: the seeded grammar behind :class:`TemplateBackend` (its phrases,
  slots and held-out wording split).
* :mod:`langqd.llm.prompts`: our prompts, one per style, and their version.
* :mod:`langqd.llm.describer`: the records of a describer job (results, failures, statistics),
  batch files and paraphrasing.
* :mod:`langqd.llm.validation`: what :class:`Validator` reports (digits, data references,
  hallucinated places).

Names that moved to a submodule still resolve here for one release, with a
:class:`DeprecationWarning`.
"""

from langqd._core._deps import require as _require

# a clear error, before an import can fail on an untested major
_require("httpx", "pydantic")

import typing as _typing

from langqd._core._deprecation import moved_attribute as _moved_attribute
from langqd.llm._batch import export_batch, import_batch
from langqd.llm._cache import CachedBackend, ResponseCache
from langqd.llm._checks import check_backend
from langqd.llm._concurrency import complete_many
from langqd.llm._ollama import OllamaBackend
from langqd.llm._openai import OpenAICompatibleBackend
from langqd.llm._paraphrase import paraphrase
from langqd.llm._protocols import AsyncLLMBackend, LLMBackend
from langqd.llm._records import ChatMessage, Completion, CompletionRequest
from langqd.llm._retry import RetryPolicy
from langqd.llm.describer import DescribeConfig, Description, describe, read_descriptions
from langqd.llm.errors import LLMError
from langqd.llm.offline import TemplateBackend
from langqd.llm.prompts import STYLES, build_request, system_prompt
from langqd.llm.validation import Validator

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # Records: what backends exchange; CompletionRequest.hash() is the cache key
    "ChatMessage",
    "CompletionRequest",
    "Completion",
    # Backends: the extension point, the HTTP backends (retried per a RetryPolicy), the offline
    # grammar backend, a request-hash cache, the conformance check and concurrent completion
    "LLMBackend",
    "AsyncLLMBackend",
    "OpenAICompatibleBackend",
    "OllamaBackend",
    "RetryPolicy",
    "TemplateBackend",
    "CachedBackend",
    "ResponseCache",
    "check_backend",
    "complete_many",
    # Failures: the base class of every backend error (the subclasses are in langqd.llm.errors)
    "LLMError",
    # Prompts: one per description style
    "STYLES",
    "build_request",
    "system_prompt",
    # Describer jobs: resumable, over an append-only results log; as Batch API files; paraphrasing
    "describe",
    "DescribeConfig",
    "Description",
    "read_descriptions",
    "export_batch",
    "import_batch",
    "paraphrase",
    # Validation: digits, data references and hallucinated places in a description
    "Validator",
]

#: Names that moved to a submodule in 0.1, by their new home: still importable from here, with a
#: DeprecationWarning, until the next release.
_MOVED: dict[str, str] = {
    **dict.fromkeys(
        (
            "LLMAuthError",
            "LLMBadRequest",
            "LLMConnectionError",
            "LLMMalformedResponse",
            "LLMQuotaExceeded",
            "LLMRateLimited",
            "LLMResponseError",
            "LLMServerError",
            "LLMTimeout",
            "LLMTruncated",
        ),
        "langqd.llm.errors",
    ),
    **dict.fromkeys(
        ("DESCRIPTOR", "PHRASES", "SLOTS", "WORDINGS", "Grammar", "Phrase", "Realisation", "grammar", "realise"),
        "langqd.llm.offline",
    ),
    **dict.fromkeys(("PROMPT_VERSION", "unambiguous_aliases"), "langqd.llm.prompts"),
    **dict.fromkeys(
        (
            "DescribeResult",
            "DescribeFailure",
            "DescribeStats",
            "MAX_TOKENS_CAP",
            "BatchExport",
            "ParaphraseRecord",
            "ParaphraseResult",
        ),
        "langqd.llm.describer",
    ),
    **dict.fromkeys(("ValidationResult", "HallucinationReport", "Mention", "OTHER_OBJECTS"), "langqd.llm.validation"),
}

if not _typing.TYPE_CHECKING:  # type checkers see only the new homes

    def __getattr__(name: str) -> object:
        """Resolve a name that moved to a submodule, with a :class:`DeprecationWarning` (one release)."""
        return _moved_attribute(__name__, name, _MOVED)
