"""Pluggable parts by name (``langqd._core._plugins``): built-ins, ``module:Attr``, entry points, stages, CLI."""

from __future__ import annotations

import importlib.metadata as metadata
import sys
import textwrap
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from langqd._core import _plugins
from langqd._core._plugins import KINDS, check_spec, entry_point_group, resolve
from langqd.cli import main
from langqd.envs import paper_layout
from langqd.errors import ConfigError
from langqd.evaluate import EventJudge
from langqd.llm import TemplateBackend, check_backend
from langqd.llm.prompts import describe_request
from langqd.pipeline import (
    AnnotateStageConfig,
    DeployStageConfig,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    load_config,
    make_backend,
    read_manifest,
    run_annotate,
    run_describe,
    run_repertoire,
)
from langqd.pipeline._deploy_stage import make_planner
from langqd.pipeline._evaluate_stage import plugin_judges
from langqd.plan import RulePlanner

#: A user's plugins: a backend, a judge, a planner and a QD algorithm factory, plus broken ones.
PLUGINS = '''
from langqd.evaluate import Judgement
from langqd.llm import Completion, CompletionRequest
from langqd.llm.errors import LLMBadRequest
from langqd.plan import RulePlanner
from langqd.qd import NoveltySearch, NoveltySearchConfig


class PathBackend:
    """Reads the path after "The robot's path:" in the user message, as a model would."""

    def __init__(self, word: str = "path") -> None:
        self.word = word

    @property
    def name(self) -> str:
        return f"path-reader:{self.word}"

    def complete(self, request):
        if not isinstance(request, CompletionRequest):
            raise LLMBadRequest("PathBackend needs a CompletionRequest")
        import json

        user = request.messages[-1].content
        points = json.loads(user.split("The robot's path:\\n", 1)[1])
        events = request.context["events"]["events"]  # a dict, not JSON text
        return Completion(f"The robot follows a {self.word} of {len(points)} points and {len(events)} places.",
                          self.name, "stop")


class SeededBackend(PathBackend):
    def __init__(self, seed: int) -> None:
        super().__init__(f"seed{seed}")


class TileJudge:
    def __init__(self, layout=None) -> None:
        self.layout = layout

    @property
    def name(self) -> str:
        return "tiles" if self.layout is not None else "tiles:no-layout"

    def judge(self, prompt, annotation, *, reference=None):
        return Judgement(1.0 if reference is not None else 0.0, "fine", self.name)


class ClashingJudge(TileJudge):
    @property
    def name(self) -> str:
        return "event"


class Nameless(TileJudge):
    """A part of every kind (backend, judge, planner) whose name is empty."""

    @property
    def name(self) -> str:
        return " "

    def complete(self, request):
        raise AssertionError("never called")

    def plan(self, prompt, layout):
        raise AssertionError("never called")


class MyPlanner(RulePlanner):
    def __init__(self, tag: str = "v1") -> None:
        super().__init__()
        self.tag = tag

    @property
    def name(self) -> str:
        return f"my-planner:{self.tag}"


def small_search(*, seed, layout, pop=8):
    config = NoveltySearchConfig(pop_size=pop, offspring=pop, archive_add=2, generations=3)
    return NoveltySearch(config, seed=seed, layout=layout)


def unseeded():
    return small_search(seed=0, layout=None)


def not_an_algorithm(*, seed):
    return object()


def boom(**kwargs):
    raise RuntimeError("no GPU here\\nsecond line")


class Outer:
    make = PathBackend


NOT_CALLABLE = 42
'''


@pytest.fixture
def plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """The name of a fresh module holding :data:`PLUGINS`, importable from ``tmp_path``."""
    name = f"user_plugins_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(PLUGINS), encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name
    sys.modules.pop(name, None)


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny annotate stage directory (one small Novelty Search run)."""
    root = tmp_path_factory.mktemp("plugins")
    config = RepertoireStageConfig.cpu(
        runs=1, pop_size=8, offspring=8, archive_add=4, generations=3, episode_steps=40, checkpoint_every=2
    )
    rep = run_repertoire(config, out=root / "repertoire", progress=False)
    return run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", progress=False)


def _one_line(info: pytest.ExceptionInfo[BaseException]) -> str:
    message = str(info.value)
    assert "\n" not in message, message
    return message


# -- the registry -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_builtin_names_resolve_to_the_table_the_stage_passes(kind: str) -> None:
    table = {"first": object(), "second": object()}
    assert resolve(kind, "first", table) is table["first"]
    assert check_spec(kind, "second", table) == "second"
    assert entry_point_group(kind) == f"langqd.{kind}"


def test_module_attr_specs_are_imported(plugins: str) -> None:
    factory = resolve("backends", f"{plugins}:PathBackend", {"offline": None}, setting="[describe] backend")
    assert factory.__name__ == "PathBackend" and factory.__module__ == plugins
    assert resolve("backends", f"{plugins}:Outer.make") is factory  # a dotted attribute reaches inside
    check_backend(factory())  # the default request is a describer's: a path-reading backend passes


def test_builtin_backends_judges_and_algorithms_keep_their_behaviour() -> None:
    assert isinstance(make_backend(DescribeStageConfig(), seed=3), TemplateBackend)
    assert RepertoireStageConfig().algorithm == "novelty-search" and not RepertoireStageConfig().plugin_algorithm
    assert type(RepertoireStageConfig.cpu(algorithm="map-elites").qd_algorithm(0, paper_layout())).__name__ == (
        "MapElites"
    )
    assert plugin_judges(EvaluateStageConfig(), paper_layout()) == {}
    assert isinstance(make_planner(DeployStageConfig()), RulePlanner)


@pytest.mark.parametrize(
    ("attr", "expected"),
    [
        ("NoSuch", "has no attribute 'NoSuch'"),
        ("PathBackand", "(did you mean 'PathBackend'?)"),
        ("NOT_CALLABLE", "names an object of type int, which is not callable"),
        ("Outer.nope", ".Outer has no attribute 'nope'"),
    ],
)
def test_a_missing_or_unusable_attribute_is_one_line_naming_the_spec(plugins: str, attr: str, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        resolve("backends", f"{plugins}:{attr}", setting="[describe] backend")
    message = _one_line(info)
    assert message.startswith(f"[describe] backend = '{plugins}:{attr}': ") or "not callable" in message
    assert expected in message and plugins in message


def test_a_missing_module_or_a_bad_spec_is_one_line() -> None:
    with pytest.raises(ConfigError) as info:
        resolve("judges", "no_such_pkg_q.judges:TileJudge", setting="[evaluate] judges")
    assert "no module named 'no_such_pkg_q'" in _one_line(info) and "PYTHONPATH" in str(info.value)
    with pytest.raises(ConfigError) as info:
        check_spec("planners", "a:b:c", ("rule",))
    assert "not of the form 'package.module:Attr'" in _one_line(info)
    with pytest.raises(ConfigError) as info:
        check_spec("planners", "rules", ("rule",), setting="[deploy] planner")
    message = _one_line(info)
    assert "[deploy] planner = 'rules': unknown planner (did you mean 'rule'?)" in message
    assert "none installed in langqd.planners" in message
    with pytest.raises(ConfigError, match="unknown plugin kind"):
        resolve("widgets", "x")


def test_an_import_error_inside_the_plugin_is_reported(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    name = f"broken_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text("import no_such_dependency_q\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError) as info:
        resolve("backends", f"{name}:X", setting="[describe] backend")
    assert f"importing {name} failed" in _one_line(info) and "no_such_dependency_q" in str(info.value)


def _dist_info(root: Path, group: str, line: str) -> None:
    """An installed distribution ``userplug`` with one entry point, as pip would leave it."""
    info = root / "userplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: userplug\nVersion: 0.1\n", encoding="utf-8")
    (info / "entry_points.txt").write_text(f"[{group}]\n{line}\n", encoding="utf-8")


def test_an_installed_entry_point_is_found_by_name(plugins: str, tmp_path: Path) -> None:
    _dist_info(tmp_path, "langqd.backends", f"path-reader = {plugins}:PathBackend")
    assert "path-reader" in _plugins.installed("backends")
    factory = resolve("backends", "path-reader", {"offline": None})
    assert factory.__name__ == "PathBackend"
    config = DescribeStageConfig.create(
        backend={"kind": "path-reader", "backend_options": {"word": "route"}}
    )  # checked on read
    assert make_backend(config).name == "path-reader:route"
    with pytest.raises(ConfigError) as info:
        DescribeStageConfig.create(backend={"kind": "path-raeder"})
    message = _one_line(info)
    assert "describe.backend.kind = 'path-raeder'" in message and "(did you mean 'path-reader'?)" in message
    assert "plugins: 'path-reader'" in message


def test_two_distributions_registering_one_name_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    points = metadata.EntryPoints(
        [
            metadata.EntryPoint("dup", "a.mod:X", "langqd.judges"),
            metadata.EntryPoint("dup", "b.mod:Y", "langqd.judges"),
        ]
    )
    monkeypatch.setattr(metadata, "entry_points", lambda group: points.select(group=group))
    with pytest.raises(ConfigError) as info:
        resolve("judges", "dup")
    assert "a.mod:X and b.mod:Y" in _one_line(info)


def test_a_failing_entry_point_load_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    points = metadata.EntryPoints([metadata.EntryPoint("gone", "no_such_pkg_q.mod:X", "langqd.planners")])
    monkeypatch.setattr(metadata, "entry_points", lambda group: points.select(group=group))
    with pytest.raises(ConfigError) as info:
        resolve("planners", "gone", setting="[deploy] planner")
    assert "loading the entry point 'no_such_pkg_q.mod:X'" in _one_line(info)


# -- the stages: building and checking each part ------------------------------------------------------------------


def test_a_plugin_backend_gets_its_options_and_the_seed_it_asks_for(plugins: str) -> None:
    config = DescribeStageConfig.create(
        backend={"kind": f"{plugins}:PathBackend", "backend_options": {"word": "route"}}
    )
    assert make_backend(config, seed=5).name == "path-reader:route"
    assert make_backend(DescribeStageConfig.create(backend={"kind": f"{plugins}:SeededBackend"}), seed=5).name == (
        "path-reader:seed5"
    )
    with pytest.raises(ConfigError, match="does not read base_url, model"):
        DescribeStageConfig.create(backend={"kind": f"{plugins}:PathBackend", "model": "m", "base_url": "http://x"})
    with pytest.raises(ConfigError, match="backend_options are the keyword arguments of a plugin"):
        DescribeStageConfig.create(backend={"backend_options": {"word": "x"}})


@pytest.mark.parametrize(
    ("spec", "options", "expected"),
    [
        ("PathBackend", {"colour": "red"}, "cannot call it as factory(colour=...): got an unexpected keyword"),
        ("boom", {}, "building it raised RuntimeError: no GPU here second line"),
        ("TileJudge", {}, "gave an object of type TileJudge, which is not a langqd.llm.LLMBackend"),
        ("SeededBackend", {"seed": 3}, "the options must not set seed"),
    ],
)
def test_a_backend_that_cannot_be_built_is_one_line(
    plugins: str, spec: str, options: dict[str, object], expected: str
) -> None:
    config = DescribeStageConfig.create(backend={"kind": f"{plugins}:{spec}", "backend_options": options})
    with pytest.raises(ConfigError) as info:
        make_backend(config, table="describe")
    message = _one_line(info)
    assert message.startswith(f"[describe.backend] kind = '{plugins}:{spec}'") and expected in message


def test_plugin_judges_get_the_layout_and_keep_their_names_apart(plugins: str) -> None:
    layout = paper_layout()
    config = EvaluateStageConfig.create(judges=["event", f"{plugins}:TileJudge"])
    built = plugin_judges(config, layout)
    assert list(built) == [f"{plugins}:TileJudge"] and built[f"{plugins}:TileJudge"].name == "tiles"
    with pytest.raises(ConfigError) as info:
        plugin_judges(EvaluateStageConfig.create(judges=["event", f"{plugins}:ClashingJudge"]), layout)
    assert "give judges of one name, 'event'" in _one_line(info)
    with pytest.raises(ConfigError) as info:
        plugin_judges(EvaluateStageConfig.create(judges=[f"{plugins}:PathBackend"]), layout)
    assert "which is not a langqd.evaluate.Judge" in _one_line(info)
    with pytest.raises(ConfigError) as info:
        EvaluateStageConfig.create(judges=["event", "evnt"])
    assert "judges[1] = 'evnt': unknown judge (did you mean 'event'?)" in _one_line(info)
    assert EventJudge(layout).name == "event"


def test_a_plugin_planner_grounds_planned_targets_only(plugins: str) -> None:
    config = DeployStageConfig.create(targets="planned", planner=f"{plugins}:MyPlanner", planner_options={"tag": "v2"})
    planner = make_planner(config)
    assert planner.name == "my-planner:v2" and planner.plan("go to the sofa", paper_layout()).end is not None
    with pytest.raises(ConfigError, match="grounds prompts only with targets = 'planned'"):
        DeployStageConfig.create(planner=f"{plugins}:MyPlanner")
    with pytest.raises(ConfigError, match="planner_options are the keyword arguments"):
        DeployStageConfig.create(targets="planned", planner_options={"tag": "x"})
    with pytest.raises(ConfigError) as info:
        make_planner(DeployStageConfig.create(targets="planned", planner=f"{plugins}:TileJudge"))
    assert "[deploy] planner" in _one_line(info) and "not a langqd.plan.Planner" in str(info.value)


def test_the_describe_stage_runs_a_user_backend_named_in_toml(plugins: str, annotated: Path, tmp_path: Path) -> None:
    toml = tmp_path / "describe.toml"
    toml.write_text(
        f'[describe.backend]\nkind = "{plugins}:PathBackend"\n\n[describe.backend.backend_options]\nword = "route"\n',
        encoding="utf-8",
    )
    config = DescribeStageConfig.from_toml(toml)
    assert config == load_config("describe", toml)
    assert config.to_toml().count("[describe.backend.backend_options]") == 1  # written back as it was read
    out = run_describe(config, annotated, out=tmp_path / "describe", progress=False)
    manifest = read_manifest(out)
    assert manifest.complete and manifest.summary["backend"] == "path-reader:route"
    recorded = manifest.config["backend"]
    assert recorded["kind"] == f"{plugins}:PathBackend" and recorded["backend_options"] == {"word": "route"}
    assert manifest.summary["descriptions"] == manifest.summary["requests"] > 0
    assert manifest.summary["examples"][0]["text"].startswith("The robot follows a route of 2 points and ")  # t = 0, 39
    assert run_describe(config, annotated, out=out, resume=True, progress=False) == out  # complete: nothing sent
    other = config.model_copy(
        update={"backend": config.backend.model_copy(update={"backend_options": {"word": "way"}})}
    )
    with pytest.raises(ConfigError, match="backend_options"):
        run_describe(other, annotated, out=out, resume=True, progress=False)


def test_the_repertoire_stage_runs_a_user_qd_algorithm(plugins: str, tmp_path: Path) -> None:
    config = RepertoireStageConfig.cpu(
        algorithm=f"{plugins}:small_search", algorithm_options={"pop": 6}, generations=3, episode_steps=30
    )
    out = run_repertoire(config, out=tmp_path / "rep", progress=False)
    manifest = read_manifest(out)
    assert manifest.complete and manifest.summary["algorithm"] == f"{plugins}:small_search"
    assert manifest.summary["elites"] > 0 and manifest.summary["robot_steps"] == (6 + 2 * 6) * 30
    assert manifest.config["algorithm_options"] == {"pop": 6}
    assert run_repertoire(config, out=out, resume=True, progress=False) == out
    with pytest.raises(ConfigError, match="algorithm_options are the keyword arguments"):
        RepertoireStageConfig.create(algorithm_options={"pop": 6})


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("not_an_algorithm", "gave an object of type object, which is not a langqd.qd.QDAlgorithm"),
        ("unseeded", "the factory must accept the keyword argument(s) seed"),
    ],
)
def test_a_bad_qd_factory_fails_before_anything_is_written(
    plugins: str, tmp_path: Path, spec: str, expected: str
) -> None:
    config = RepertoireStageConfig.cpu(algorithm=f"{plugins}:{spec}", generations=2, episode_steps=20)
    with pytest.raises(ConfigError) as info:
        run_repertoire(config, out=tmp_path / "rep", progress=False)
    assert _one_line(info).startswith(f"[repertoire] algorithm = '{plugins}:{spec}'") and expected in str(info.value)
    assert not (tmp_path / "rep").exists() or not any((tmp_path / "rep").iterdir())


# -- the command line -------------------------------------------------------------------------------------------


def test_the_cli_takes_the_same_strings_and_exits_2_on_a_bad_spec(
    plugins: str, annotated: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["describe", "--annotations", str(annotated), "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "a"), "--backend", "no_such_pkg_q:Backend"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[describe.backend] kind = 'no_such_pkg_q:Backend': no module named" in err
    assert main([*argv, "--out", str(tmp_path / "b"), "--backend", "a:b:c"]) == 2
    assert "not of the form 'package.module:Attr'" in capsys.readouterr().err
    assert main([*argv, "--out", str(tmp_path / "c"), "--backend", f"{plugins}:TileJudge"]) == 2
    assert "which is not a langqd.llm.LLMBackend" in capsys.readouterr().err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())
    monkeypatch.chdir(tmp_path)  # the module sits in the current directory, as a user's would
    assert main([*argv, "--out", str(tmp_path / "d"), "--backend", f"{plugins}:PathBackend"]) == 0
    assert read_manifest(tmp_path / "d").summary["backend"] == "path-reader:path"
    assert main(["evaluate", "--deployment", str(tmp_path), "--out", str(tmp_path / "e"), "--judge", "evnt"]) == 2
    assert "judges[0] = 'evnt': unknown judge" in capsys.readouterr().err


def test_the_default_check_backend_request_is_a_describers() -> None:
    request = describe_request()
    system, user = request.messages
    assert system.role == "system" and user.content.startswith("The robot's path:\n[{")
    assert request.context is not None and request.context["task"] == "describe"
    assert isinstance(request.context["events"], dict) and request.temperature == 0.0
    check_backend(TemplateBackend(seed=0))  # the offline grammar answers it (it did not answer the old default)


def test_a_plugin_whose_name_is_empty_is_one_line_naming_its_kind(plugins: str) -> None:
    spec = f"{plugins}:Nameless"
    with pytest.raises(ConfigError) as info:
        make_backend(DescribeStageConfig.create(backend={"kind": spec}), table="describe")
    assert _one_line(info) == f"[describe.backend] kind = {spec!r}: its backend's name must be a non-empty str, got ' '"
    with pytest.raises(ConfigError) as info:
        plugin_judges(EvaluateStageConfig.create(judges=[spec]), paper_layout())
    assert _one_line(info) == f"[evaluate] judges = {spec!r}: its judge's name must be a non-empty str, got ' '"
    with pytest.raises(ConfigError) as info:
        make_planner(DeployStageConfig.create(targets="planned", planner=spec))
    assert _one_line(info) == f"[deploy] planner = {spec!r}: its planner's name must be a non-empty str, got ' '"
