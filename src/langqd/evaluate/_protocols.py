"""Extension points of ``langqd.evaluate``: what a judge and a deployable policy must offer.

:class:`Judge` scores how well a trajectory follows a prompt (:func:`~langqd.evaluate.check_judge`
tests one); :class:`GenerativePolicy` is anything :func:`~langqd.evaluate.deploy` can evaluate,
the extension point most users implement (:func:`~langqd.evaluate.check_generative_policy`
tests one). Both are runtime-checkable structural protocols.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from langqd._core._types import FloatArray
from langqd.annotate import Annotation
from langqd.envs import Policy, Trajectory
from langqd.evaluate._judgement import Judgement

__all__ = ["GenerativePolicy", "Judge", "accepts_seed"]


@runtime_checkable
class GenerativePolicy(Protocol):
    """A policy steered by text and a target behaviour descriptor: what :func:`deploy` evaluates.

    ``condition`` binds B prompts and (B, 2) world-frame target BDs and returns a
    :class:`langqd.envs.Policy` that drives B robots (robot i follows prompt i towards target i).
    If ``condition`` also accepts a ``seed=`` keyword, :func:`deploy` passes one seed per
    batch so that stochastic policies are reproducible; otherwise the policy owns its
    randomness. ``langqd.model.TransformerPolicy`` is one implementation.
    """

    def condition(self, prompts: Sequence[str], target_bds: FloatArray) -> Policy:
        """Bind B prompts and (B, 2) world-frame targets; return a Policy for B robots."""
        ...


@runtime_checkable
class Judge(Protocol):
    """What every judge provides: a ``name`` and ``judge(prompt, annotation, *, reference=None)``.

    * ``name``: a short, stable identifier (``"event"``, ``"llm:<backend>:default"``);
      :attr:`Judgement.judge` carries it.
    * ``judge(prompt, annotation, *, reference=None)``: a :class:`Judgement` of how well the
      trajectory annotated by ``annotation`` follows ``prompt``; ``reference`` is an optional
      trajectory that does what the prompt asks (path metrics use it, other judges may
      ignore it). Every prompt, the empty one included, gives a Judgement: a score of
      :data:`SCORES`, or a missing one (``parsed=False``, ``score=nan``) with the reason.
      Deterministic judges give equal judgements for equal inputs.

    :func:`~langqd.evaluate.check_judge` tests an implementation; ``docs/extending/judge.md``
    shows a complete example.
    """

    @property
    def name(self) -> str:
        """A short, stable identifier of the judge (and its settings, when they matter)."""
        ...

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        """Score how well the annotated trajectory follows ``prompt``."""
        ...


def accepts_seed(policy: GenerativePolicy) -> bool:
    """Whether ``policy.condition`` takes a ``seed`` keyword (explicitly named, not via ``**kwargs``)."""
    try:
        parameters = inspect.signature(policy.condition).parameters
    except (TypeError, ValueError):  # builtins or C callables without a signature
        return False
    param = parameters.get("seed")
    return param is not None and param.kind in (param.POSITIONAL_OR_KEYWORD, param.KEYWORD_ONLY)
