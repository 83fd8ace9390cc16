"""Describer jobs: one description per annotation and style, resumable, and their records.

* :func:`describe` (:class:`DescribeConfig`) -> :class:`DescribeResult`: the jobs over an
  append-only results log, each :class:`Description` validated, each failure a
  :class:`DescribeFailure`, counted in :class:`DescribeStats`; :func:`read_descriptions` reads a
  log back; :data:`MAX_TOKENS_CAP` bounds the retry of a truncated answer.
* :func:`export_batch` -> :class:`BatchExport`, :func:`import_batch`: the same jobs as OpenAI
  Batch API / ``vllm run-batch`` files.
* :func:`paraphrase` -> :class:`ParaphraseResult` (one :class:`ParaphraseRecord` per text): an
  optional LLM rewording pass, accepted only when it keeps the places in order.

:func:`describe`, :class:`DescribeConfig`, :class:`Description`, :func:`read_descriptions`,
:func:`export_batch`, :func:`import_batch` and :func:`paraphrase` are also in :mod:`langqd.llm`.
"""

from langqd.llm._batch import BatchExport, export_batch, import_batch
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
from langqd.llm._paraphrase import ParaphraseRecord, ParaphraseResult, paraphrase

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # Describing
    "describe",
    "DescribeConfig",
    "DescribeResult",
    "Description",
    "DescribeFailure",
    "DescribeStats",
    "MAX_TOKENS_CAP",
    "read_descriptions",
    # Batch files
    "export_batch",
    "import_batch",
    "BatchExport",
    # Paraphrasing
    "paraphrase",
    "ParaphraseResult",
    "ParaphraseRecord",
]
