"""``check_generative_policy``: the built-in policies pass, each broken rule of the contract fails with its reason."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from langqd.envs import generate_maze
from langqd.errors import InputError
from langqd.evaluate import GenerativePolicy, RandomMLPPolicy, RetrievalPolicy, check_generative_policy
from langqd.model import pretrained_policy
from langqd.qd import NoveltySearch, NoveltySearchConfig, run


class _Robots:
    """B robots that send one fixed command (or whatever ``make`` gives) each step."""

    def __init__(self, n: int, make) -> None:  # type: ignore[no-untyped-def]
        self.n, self.make = n, make

    def reset(self, n: int) -> None:
        self.n = n

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.asarray(self.make(len(observations)), dtype=np.float64)


class Straight:
    """A correct policy: every robot drives straight ahead (prompt and target ignored)."""

    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> _Robots:
        targets = np.asarray(target_bds, dtype=np.float64)
        if targets.shape != (len(prompts), 2):
            raise InputError("one target per prompt")
        return _Robots(len(prompts), lambda n: np.full((n, 2), 2.0))


class NotARobot(Straight):
    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> object:  # type: ignore[override]
        return "robots"


class NaNActions(Straight):
    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> _Robots:
        return _Robots(len(prompts), lambda n: np.full((n, 2), np.nan))


class Lenient(Straight):
    """Pairs prompts and targets silently even when their counts differ."""

    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> _Robots:
        return _Robots(len(prompts), lambda n: np.full((n, 2), 2.0))


class Unseeded(Straight):
    """Takes a seed but ignores it: two runs with seed 0 differ."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng()

    def condition(self, prompts: Sequence[str], target_bds: np.ndarray, seed: int | None = None) -> _Robots:
        super().condition(prompts, target_bds)
        return _Robots(len(prompts), lambda n: self.rng.uniform(-2, 2, (n, 2)))


class Crashes(Straight):
    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> _Robots:
        raise RuntimeError("boom")


def test_the_builtin_policies_and_a_toy_pass() -> None:
    repertoire = run(
        NoveltySearch(NoveltySearchConfig(pop_size=8, offspring=8, archive_add=4), seed=0),
        generations=2,
        progress=False,
    )
    for policy in (Straight(), RetrievalPolicy(repertoire.repertoire), RandomMLPPolicy(0), pretrained_policy()):
        assert isinstance(policy, GenerativePolicy)
        check_generative_policy(policy)  # silent when every rule holds
    check_generative_policy(Straight(), layout=generate_maze(seed=1), steps=5)


@pytest.mark.parametrize(
    ("policy", "message"),
    [
        (object(), "has no condition"),
        (NotARobot(), "must return a langqd.envs.Policy"),
        (NaNActions(), "finite"),
        (Lenient(), "must raise: one target per prompt"),
        (Unseeded(), "seed=0) twice gave different actions"),
        (Crashes(), "raised RuntimeError: boom"),
    ],
)
def test_each_broken_rule_fails_with_its_reason(policy: object, message: str) -> None:
    with pytest.raises(InputError, match="GenerativePolicy check failed") as info:
        check_generative_policy(policy)  # type: ignore[arg-type]
    assert message in str(info.value)


def test_a_policy_that_owns_its_randomness_passes_without_determinism() -> None:
    check_generative_policy(Unseeded(), deterministic=False)
