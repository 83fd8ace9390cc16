"""``langqd score`` (the human-scoring page of a deployment) and ``langqd report --human-scores``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from langqd.cli import main
from langqd.errors import ConfigError
from langqd.evaluate.human import read_scores
from langqd.pipeline import ReportStageConfig, load_deployment, read_manifest, run_report
from tests.pipeline.conftest import Chain

ROOT = Path(__file__).resolve().parents[2]


def _serve(deployment: Path, out: Path, *, ignore_sigint: bool = False) -> tuple[subprocess.Popen[str], str]:
    """Start ``langqd score`` on a free loopback port; return the process and the page's address.

    ``ignore_sigint``: start it with SIGINT ignored, as a shell does for a background job (``cmd &``
    in a script, or pytest itself run so): what it inherits from such a parent.
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    command = [sys.executable, "-m", "langqd", "score", "--deployment", str(deployment), "--out", str(out)]
    command += ["--port", "0", "--rater", "ann"]
    if ignore_sigint:
        command = ["sh", "-c", 'trap "" INT; exec "$@"', "sh", *command]
    proc = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    first = proc.stdout.readline()
    if not first.startswith("scoring page: "):
        proc.kill()
        raise AssertionError(f"no address printed: {first!r} {proc.stderr.read() if proc.stderr else ''}")
    url = first.split(": ", 1)[1].strip()
    proc.stdout.readline()  # the line with the items and the scores file
    return proc, url


def _stop(proc: subprocess.Popen[str], sig: signal.Signals = signal.SIGINT) -> str:
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    assert proc.returncode == 0, err[-2000:]
    return out


@pytest.mark.parametrize(
    ("sig", "ignore_sigint"), [(signal.SIGINT, True), (signal.SIGTERM, False)], ids=["ignored-SIGINT", "SIGTERM"]
)
def test_score_stops_on_sigint_even_if_inherited_ignored_and_on_sigterm(
    chain: Chain, tmp_path: Path, sig: signal.Signals, ignore_sigint: bool
) -> None:
    proc, url = _serve(chain.deploy, tmp_path / "score", ignore_sigint=ignore_sigint)
    try:
        base = url.split("?")[0]
        item = httpx.get(base + "api/next", params={"rater": "ann"}, timeout=10).json()["item"]["item_id"]
        answer = httpx.post(base + "api/score", json={"rater": "ann", "item_id": item, "score": 4}, timeout=10)
        assert answer.status_code == 200, answer.text
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    text = _stop(proc, sig)
    assert "stopped; scores of 1 rater(s): ann 1" in text
    assert read_scores(tmp_path / "score" / "scores.jsonl").n_scores == 1


def test_score_serves_on_loopback_saves_scores_and_resumes(chain: Chain, tmp_path: Path) -> None:
    out = tmp_path / "score"
    cases = [c.case_id for c in load_deployment(chain.deploy).cases]
    proc, url = _serve(chain.deploy, out)
    try:
        assert url.startswith("http://127.0.0.1:") and url.endswith("/?rater=ann")
        base = url.split("?")[0]
        first = httpx.get(base + "api/next", params={"rater": "ann"}, timeout=10).json()
        assert first["progress"] == {"scored": 0, "total": len(cases)}
        assert first["item"]["item_id"] in cases and first["item"]["target_bd"] is not None
        image = httpx.get(base + first["item"]["image_url"].lstrip("/"), timeout=10)
        assert image.content[:8] == b"\x89PNG\r\n\x1a\n"
        for i, case_id in enumerate(cases[:2]):
            answer = httpx.post(
                base + "api/score", json={"rater": "ann", "item_id": case_id, "score": 3 + i}, timeout=10
            )
            assert answer.status_code == 200, answer.text
    finally:
        text = _stop(proc)
    assert "ann 2" in text
    scores = read_scores(out / "scores.jsonl")
    assert scores.for_rater("ann") == {cases[0]: 3, cases[1]: 4}
    manifest = read_manifest(out)
    assert manifest.stage == "score" and manifest.input_dir("deployment") == chain.deploy.resolve()
    # a restart on the same directory continues: ann's scores are there, the next item is a new one
    proc, url = _serve(chain.deploy, out)
    try:
        base = url.split("?")[0]
        again = httpx.get(base + "api/next", params={"rater": "ann"}, timeout=10).json()
        assert again["progress"]["scored"] == 2 and again["item"]["item_id"] not in cases[:2]
        httpx.post(base + "api/score", json={"rater": "bob", "item_id": cases[0], "score": 9}, timeout=10)
    finally:
        _stop(proc)
    assert read_scores(out / "scores.jsonl").raters == ("ann", "bob")


def test_score_refuses_a_directory_that_is_not_a_deployment(chain: Chain, tmp_path: Path) -> None:
    assert main(["score", "--deployment", str(chain.evaluate), "--out", str(tmp_path / "s"), "--port", "0"]) == 2


def _scored(chain: Chain, out: Path) -> Path:
    """A score directory of the transformer deployment with two raters' scores of every case."""
    from langqd.pipeline import ScoreStageConfig, open_scoring

    server = open_scoring(ScoreStageConfig(), chain.deploy, out=out)
    try:
        for k, item in enumerate(server.session.items):
            server.session.record("ann", item.item_id, (3 * k) % 11)
            server.session.record("bob", item.item_id, (5 * k + 2) % 11)
    finally:
        server.close()
    return out / "scores.jsonl"


def test_report_with_human_scores_writes_the_agreement_table_and_figure(chain: Chain, tmp_path: Path) -> None:
    scores = _scored(chain, tmp_path / "score")
    out = tmp_path / "report"
    argv = ["report", "--evaluation", str(chain.evaluate), "--evaluation", str(chain.evaluate_retrieval)]
    assert main([*argv, "--human-scores", str(scores), "--out", str(out), "--quiet"]) == 0
    data = json.loads((out / "agreement.json").read_text())
    assert data["policy"] == "transformer" and data["raters"] == 2
    assert data["scored_cases"] == len(load_deployment(chain.deploy).cases)
    for report in data["judges"].values():
        for metric in ("mse", "mae", "kendall_tau_b", "pearson", "spearman"):
            assert report[metric]["value"] is not None, metric
            assert report[metric]["ci_low"] <= report[metric]["value"] <= report[metric]["ci_high"], metric
    markdown = (out / "report.md").read_text()
    assert "## Agreement with human scores" in markdown
    assert "| judge | pairs | MSE | MAE | Kendall tau-b | Pearson r | Spearman rho |" in markdown
    assert (out / "figures" / "agreement.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "figures/agreement.png" in json.loads((out / "report.json").read_text())["figures"]
    manifest = read_manifest(out)
    assert manifest.input_dir("human_scores") == scores.parent.resolve()
    assert list(manifest.inputs["human_scores"]["files"]) == ["scores.jsonl"]
    assert manifest.outputs["agreement"] == "agreement.json"


def test_report_checks_the_human_scores_before_writing_anything(chain: Chain, tmp_path: Path) -> None:
    scores = _scored(chain, tmp_path / "score")  # scores of the transformer deployment
    out = tmp_path / "report"
    argv = ["report", "--human-scores", str(scores), "--out", str(out), "--quiet"]
    assert main([*argv, "--evaluation", str(chain.evaluate_retrieval)]) == 2  # another deployment's evaluation
    assert not out.exists() or not any(out.iterdir())  # no sub-report, no "running" manifest
    assert main([*argv, "--evaluation", str(chain.evaluate)]) == 0  # corrected: the same --out, no --resume
    assert read_manifest(out).status == "complete"
    assert (out / "agreement.json").is_file()


def test_report_refuses_human_scores_of_another_deployment_or_outside_a_score_directory(
    chain: Chain, tmp_path: Path
) -> None:
    scores = _scored(chain, tmp_path / "score")
    with pytest.raises(ConfigError, match="none of the evaluations"):
        run_report(
            ReportStageConfig(figures=False),
            [chain.evaluate_retrieval],
            out=tmp_path / "r1",
            human_scores=scores,
            progress=False,
        )
    loose = tmp_path / "loose.jsonl"
    loose.write_bytes(scores.read_bytes())
    with pytest.raises(ConfigError, match="langqd score"):
        run_report(ReportStageConfig(), [chain.evaluate], out=tmp_path / "r2", human_scores=loose, progress=False)
    assert not (tmp_path / "r2").exists()  # refused before any work
