"""Names that moved in 0.1 still resolve at their old address for one release, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import warnings

import pytest

#: (old package, name, new home) for every moved name.
MOVED = [
    (package, name, home)
    for package in ("langqd.evaluate", "langqd.llm", "langqd.model")
    for name, home in importlib.import_module(package)._MOVED.items()
]


def test_the_moved_names_are_the_ones_expected() -> None:
    homes = {(p, n): h for p, n, h in MOVED}
    assert homes[("langqd.evaluate", "encode_png")] == "langqd.evaluate.human"
    assert homes[("langqd.evaluate", "quantise_score")] == "langqd.evaluate.judges"
    assert homes[("langqd.evaluate", "AgreementReport")] == "langqd.evaluate.selection"
    assert homes[("langqd.evaluate", "REPORT_FORMAT")] == "langqd.evaluate.report"
    assert homes[("langqd.llm", "PHRASES")] == "langqd.llm.offline"
    assert homes[("langqd.llm", "LLMBadRequest")] == "langqd.llm.errors"
    assert homes[("langqd.model", "split_rows")] == "langqd.qd"
    assert homes[("langqd.model", "lr_at")] == "langqd.model.training"
    assert len(MOVED) == 42 + 32 + 4


@pytest.mark.parametrize(("package", "name", "home"), MOVED, ids=lambda v: str(v))
def test_a_moved_name_resolves_warns_and_is_the_same_object(package: str, name: str, home: str) -> None:
    module = importlib.import_module(package)
    new = importlib.import_module(home)
    assert name in new.__all__, f"{home} should export {name}"
    assert name not in module.__all__ and name not in vars(module)
    with pytest.warns(DeprecationWarning, match=rf"^{package}\.{name} is deprecated; import it from {home}$") as w:
        old = getattr(module, name)
    assert old is getattr(new, name)
    assert w[0].filename == __file__, "the warning should point at the caller"


def test_from_import_of_a_moved_name_warns_at_the_import_line() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from langqd.evaluate import encode_png  # type: ignore[attr-defined]
    from langqd.evaluate.human import encode_png as new

    assert encode_png is new
    # the import machinery looks the name up twice for a package (hasattr, then getattr): the same
    # warning at the same line, which the default filters show once
    assert {str(w.message) for w in caught} == {
        "langqd.evaluate.encode_png is deprecated; import it from langqd.evaluate.human"
    }
    assert {w.filename for w in caught} == {__file__}


def test_qd_split_is_deprecated_in_favour_of_split_rows() -> None:
    import langqd.qd
    from langqd.qd._split import split

    with pytest.warns(DeprecationWarning, match=r"^langqd\.qd\.split is deprecated; use split_rows\(") as w:
        old = langqd.qd.split
    assert old is split
    assert w[0].filename == __file__
    assert "split" not in langqd.qd.__all__ and "split_rows" in langqd.qd.__all__


@pytest.mark.parametrize("package", ["langqd.evaluate", "langqd.llm", "langqd.model", "langqd.qd"])
def test_an_unknown_name_is_still_an_attribute_error(package: str) -> None:
    module = importlib.import_module(package)
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018
    assert not hasattr(module, "no_such_name")
