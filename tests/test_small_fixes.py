"""Issue 24, "7. Smaller ones": generate's help and checkpoint errors, layout show paper, the quickstart's
report folder, reports on a custom maze, plot_gallery on arrays, the offline grammar, the training curve."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest

from langqd.annotate import event_program, synthetic_annotations
from langqd.cli import main
from langqd.envs import paper_layout
from langqd.errors import InputError
from langqd.evaluate import Deployment, EvalCase, build_report, write_report
from langqd.llm._grammar import Wording
from langqd.llm.offline import DESCRIPTOR, realise
from langqd.pipeline import ReportStageConfig

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]


def _one_line(err: str) -> str:
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


# -- a. generate --help and a wrong --checkpoint -------------------------------------------------
def test_generate_help_shows_where_a_train_stage_puts_its_checkpoint(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["generate", "--help"])
    text = capsys.readouterr().out
    assert "--checkpoint runs/x/train/run/best" in text
    assert "runs/x/train/best" not in text


def test_a_directory_without_a_checkpoint_is_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    train = tmp_path / "train"
    (train / "run" / "best").mkdir(parents=True)
    (train / "run" / "best" / "checkpoint.json").write_text("{}")  # only its presence is looked at first
    out = tmp_path / "g"
    argv = ["generate", "--prompt", "Go to the sofa.", "--target", "500", "100", "--out", str(out)]
    assert main([*argv, "--checkpoint", str(train)]) == 2
    err = _one_line(capsys.readouterr().err)
    assert f"{train} holds no checkpoint" in err and "<train>/run/best" in err
    assert f"did you mean {train / 'run' / 'best'}?" in err
    assert "save_checkpoint" not in err
    assert main([*argv, "--checkpoint", str(tmp_path / "nowhere")]) == 2
    err = _one_line(capsys.readouterr().err)
    assert "does not exist" in err and "<train>/run/best" in err and "did you mean" not in err
    assert not out.exists()  # refused before any work


# -- e. layout show paper --------------------------------------------------------------------------
def test_layout_show_takes_the_name_paper(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "paper.png"
    assert main(["layout", "show", "paper", "--out", str(png)]) == 0
    assert "paper-maze" in capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["layout", "show", str(tmp_path / "missing.json"), "--out", str(png), "--quiet"]) == 2


# -- d. the quickstart says where its report is -----------------------------------------------------
def test_the_quickstart_prints_where_its_report_is(tmp_path: Path) -> None:
    page = (ROOT / "docs" / "quickstart.md").read_text(encoding="utf-8")
    (code,) = re.findall(r"^```python\n(.*?)^```", page, flags=re.MULTILINE | re.DOTALL)
    script = tmp_path / "quickstart.py"
    script.write_text("import matplotlib\nmatplotlib.use('Agg')\n" + code, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (line,) = [x for x in proc.stdout.splitlines() if x.startswith("report: ")]
    report = Path(line.removeprefix("report: ").split(" ", 1)[0])
    assert report.name == "report.md" and report.is_file()
    assert str(report.parent) in line and (report.parent / "report.json").is_file()


# -- f. a report on a custom maze ------------------------------------------------------------------
def _toy(layout_name: str, prompt: str = "go to the sofa") -> Deployment:
    cases = (
        EvalCase(prompt, np.array([0.0, 0.0]), "a", style="request"),
        EvalCase("visit the bed", np.array([10.0, 10.0]), "b"),
    )
    poses = np.zeros((2, 2, 2, 3))
    poses[:, :, -1, :2] = [[[3.0, 4.0], [6.0, 8.0]], [[10.0, 10.0], [10.0, 30.0]]]
    return Deployment(
        cases, np.zeros((2, 2, 2, 5)), np.zeros((2, 2, 2, 2)), poses, diagonal=100.0, layout_name=layout_name
    )


class _Scored:
    def __init__(self, score: float, parsed: bool = True) -> None:
        self.score, self.parsed = score, parsed


def test_an_evaluation_report_compares_to_the_paper_only_on_its_maze(tmp_path: Path) -> None:
    judged = {"event": [_Scored(0.8), _Scored(0.6)], "llm": [_Scored(float("nan"), False)] * 2}
    paper = write_report(build_report(_toy("paper-maze"), judged), tmp_path / "p", figures=False)
    md = paper["markdown"].read_text(encoding="utf-8")
    assert "| metric | value | paper |" in md and "≈ 7 %" in md
    other = write_report(build_report(_toy("my-maze"), judged), tmp_path / "o", figures=False)
    md = other["markdown"].read_text(encoding="utf-8")
    assert "# Evaluation report (my-maze)" in md
    assert "paper" not in md and "≈ 7 %" not in md and "0.74" not in md
    assert "| metric | value |\n|---|---|\n| median BD error, best of 2 | 2.5 % |\n" in md
    style_header = next(line for line in md.splitlines() if line.startswith("| style |"))
    assert "(event)" in style_header and "(llm)" not in style_header  # n/a for every style: no column


def test_the_pipeline_report_is_titled_with_its_layout_and_drops_all_na_columns() -> None:
    from langqd.pipeline._report_markdown import report_markdown as _markdown

    policy = {
        "label": "steering",
        "report": "steering/report.md",
        "cases": 6,
        "rollouts": 2,
        "bd": {"median_best": 0.12, "mean_all": 0.2},
        "judges": {"event": {"median": 0.3}, "llm": {"median": None}},
    }
    text = f"Can you make a policy that goes from the fridge to {DESCRIPTOR}?"
    data: dict[str, Any] = {
        "layout": {"name": "maze-4x4-loops0-seed3", "objects": ["stove"]},
        "pipeline": {
            "describe": {
                "examples": [{"style": "request", "trajectory_index": 3, "text": text}],
                "styles": {"request": 1},
                "valid": 1,
                "descriptions": 1,
                "backend": "template:train:0",
            }
        },
        "policies": [policy],
        "figures": [],
        "notes": [],
    }
    md = _markdown(ReportStageConfig(title="langqd demo"), data)
    assert md.startswith("# langqd demo (maze-4x4-loops0-seed3)\n")
    assert "The paper" not in md and "7 %" not in md
    header = next(line for line in md.splitlines() if line.startswith("| policy |"))
    assert "median event" in header and "llm" not in header and "n/a" not in md
    assert "DESCRIPTOR" not in md and "goes from the fridge to the target?" in md
    data["layout"]["name"] = "paper-maze"
    md = _markdown(ReportStageConfig(title="langqd demo"), data)
    assert md.startswith("# langqd demo (paper-maze)\n") and "The paper: median BD error" in md


def test_the_quick_demo_on_a_custom_maze_shows_no_paper_and_no_na_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    layout = tmp_path / "maze.json"
    maze = ["--seed", "3", "--rows", "4", "--cols", "4", "--objects", "6"]
    assert main(["layout", "generate", *maze, "--out", str(layout), "--quiet"]) == 0
    name = json.loads(layout.read_text(encoding="utf-8"))["name"]
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--layout", str(layout), "--out", str(out)]) == 0
    screen = capsys.readouterr().out
    header = next(line for line in screen.splitlines() if "trained here" in line)
    # on another maze the shipped paper-maze policy runs zero-shot ([deploy] any_layout = true, see
    # langqd.demo): its column is shown because it has numbers; a column of n/a only would be left out
    assert header.split() == ["trained", "here", "|", "retrieval", "|", "pretrained"]
    assert not [line for line in screen.splitlines() if "BD error" in line and "n/a" in line]
    reports = [out / "report" / "report.md", *sorted((out / "report").glob("*/report.md"))]
    assert len(reports) == 4  # the pipeline's, then one per policy: pretrained (zero-shot), retrieval, steering
    assert [p.parent.name for p in reports[1:]] == ["pretrained", "retrieval", "steering"]
    top = reports[0].read_text(encoding="utf-8")
    assert top.startswith(f"# langqd demo ({name})")
    for path in reports:
        md = path.read_text(encoding="utf-8")
        assert "≈ 7 %" not in md and "about 7 %" not in md and "| paper |" not in md and "0.74" not in md, path
        assert "DESCRIPTOR" not in md, path
        _assert_no_na_column(md)


def _assert_no_na_column(md: str) -> None:
    """No Markdown table of ``md`` has a column whose every body cell is n/a."""
    tables: list[list[list[str]]] = []
    rows: list[list[str]] = []
    for line in [*md.splitlines(), ""]:
        if line.startswith("|"):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]])
        elif rows:
            tables.append(rows)
            rows = []
    for table in tables:
        body = table[2:]
        for k, heading in enumerate(table[0]):
            assert not body or any(row[k] != "n/a" for row in body), f"column {heading!r} is n/a in every row"


# -- g. plot_gallery on world-position arrays --------------------------------------------------------
def test_plot_gallery_takes_world_position_arrays() -> None:
    from langqd.evaluate.plots import plot_gallery

    layout = paper_layout()
    t = np.linspace(0.0, 1.0, 50)[:, None]
    one = np.hstack([60 + 400 * t, 450 - 300 * t])  # (T, 2), world frame
    batch = np.stack([one, one + 20.0, one - 20.0])  # (B, T, 2)
    fig = plot_gallery(layout, one, ["one path"])
    assert fig.axes[0].get_title() == "one path"
    fig = plot_gallery(layout, batch, ["a", "b", "c"], ncols=3)
    assert [ax.get_title() for ax in fig.axes[:3]] == ["a", "b", "c"]
    fig = plot_gallery(layout, [one, batch[:2]], ["x", "y", "z"])  # a list of arrays: one panel per path
    assert [ax.get_title() for ax in fig.axes[:3]] == ["x", "y", "z"]
    with pytest.raises(InputError, match="prompts"):
        plot_gallery(layout, batch)
    with pytest.raises(InputError, match="one entry per trajectory"):
        plot_gallery(layout, batch, ["a"])
    with pytest.raises(InputError, match=r"\(T, 2\)"):
        plot_gallery(layout, np.zeros((3, 4, 5, 2)), ["a"])


def test_plot_gallery_writes_out_the_descriptor_placeholder() -> None:
    from langqd.evaluate.plots import plot_gallery

    dep = _toy("paper-maze", prompt=f"Can you make a policy that goes to {DESCRIPTOR}?")
    fig = plot_gallery(paper_layout(), dep, ncols=2)
    title = fig.axes[0].get_title()
    assert "DESCRIPTOR" not in title and "goes to the target (0, 0)?" in title.replace("\n", " ")


# -- h. the offline grammar's request style ----------------------------------------------------------
@pytest.mark.parametrize("wording", ["train", "test"])
def test_a_request_never_repeats_its_verb_as_a_gerund(wording: Wording) -> None:
    """ "a policy that goes, going over the tile" -> the waypoint takes another verb ("crossing", "passing")."""
    layout = paper_layout()
    programs = [event_program(a) for a in synthetic_annotations(150, seed=4, layout=layout)]
    seen = 0
    for k, program in enumerate(programs):
        for seed in range(4):
            text = realise(program, "request", wording=wording, seed=1000 * k + seed).text
            for verb, gerund in (("goes", "going"), ("drives", "driving"), ("rolls", "rolling")):
                if re.search(rf"\bthat {verb}\b", text):
                    seen += "," in text
                    assert gerund not in text, text
    assert seen > 20  # the check met many requests with waypoints


# -- i. the training curve of a short run -----------------------------------------------------------------
class _TrainManifest:
    def __init__(self, metrics: Path, steps: int) -> None:
        self.metrics, self.summary = metrics, {"model": "steering", "steps": steps}

    def output(self, name: str) -> Path:
        assert name == "metrics"
        return self.metrics


def _drawn_training_figure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, logged: list[int], steps: int) -> Any:
    import langqd.pipeline._report_figures as report

    rows = [{"step": s, "loss": 9.0 - 0.01 * s, **({"val_mean_error": 0.3} if s == steps else {})} for s in logged]
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    figures: list[Any] = []

    def keep(fig: Any, path: Path) -> str:
        figures.append(fig)
        return path.name

    monkeypatch.setattr(report, "_png", keep)
    assert report._training_figure(cast(Any, _TrainManifest(metrics, steps)), tmp_path) == "training_loss.png"
    return figures[0]


def test_a_short_training_curve_marks_its_points_and_says_how_many(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fig = _drawn_training_figure(tmp_path, monkeypatch, [3, 6, 9, 12], 12)
    ax = fig.axes[0]
    (train,) = ax.get_lines()
    assert train.get_marker() == "o" and len(train.get_xdata()) == 4
    assert "12 optimiser steps" in ax.get_title() and "4 times" in ax.get_title()
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    assert "training loss (4 logged points)" in labels and "closed-loop val BD error (1 evaluation)" in labels
    long = _drawn_training_figure(tmp_path, monkeypatch, list(range(25, 1501, 25)), 1500)
    (train,) = long.axes[0].get_lines()
    assert train.get_marker() in ("None", None, "") and long.axes[0].get_title() == "Training: 1500 optimiser steps"
