"""The offline describer: a seeded grammar that words annotations without a network or a key.

* :class:`TemplateBackend`: an :class:`~langqd.llm.LLMBackend` that answers describer requests
  from the grammar (deterministic for a seed).
* :func:`grammar` -> :class:`Grammar`: the phrases (:data:`PHRASES`, each a :class:`Phrase`
  with its :data:`SLOTS`) and the held-out wording split (:data:`WORDINGS`);
  :func:`realise` -> :class:`Realisation`: one description and the phrases it used;
  :data:`DESCRIPTOR`: the placeholder for the behaviour descriptor in a prompt.

:class:`TemplateBackend` is also in :mod:`langqd.llm`.
"""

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

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The backend
    "TemplateBackend",
    # The grammar
    "grammar",
    "Grammar",
    "PHRASES",
    "Phrase",
    "SLOTS",
    "WORDINGS",
    "DESCRIPTOR",
    # One description
    "realise",
    "Realisation",
]
