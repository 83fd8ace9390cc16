"""``[repertoire] executor = "dask"``: a 2-worker LocalCluster (processes) gives the local run's repertoire."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from langqd.errors import ConfigError
from langqd.pipeline import RepertoireStageConfig, run_repertoire
from langqd.qd import Repertoire

TINY = {"pop_size": 6, "offspring": 6, "archive_add": 2, "generations": 2, "episode_steps": 30}


def test_dask_local_cluster_gives_the_local_repertoire(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    local = run_repertoire(RepertoireStageConfig.cpu(**TINY), out=tmp_path / "local", progress=False)
    dask = RepertoireStageConfig.cpu(**TINY, executor="dask", workers=2)
    spread = run_repertoire(dask, out=tmp_path / "dask", progress=False)
    a, b = Repertoire.load(local / "repertoire"), Repertoire.load(spread / "repertoire")
    for name in ("genomes", "observations", "actions", "poses", "novelty"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    manifest = json.loads((spread / "manifest.json").read_text())
    assert manifest["config"]["executor"] == "dask" and manifest["config"]["workers"] == 2  # recorded
    # the executor is how the stage runs, not what it computes: a resume may change it
    again = run_repertoire(RepertoireStageConfig.cpu(**TINY), out=spread, resume=True, progress=False)
    assert again == spread
    with pytest.raises(ConfigError, match="other settings"):  # a setting that does change the result still counts
        run_repertoire(RepertoireStageConfig.cpu(**{**TINY, "k": 3}), out=spread, resume=True, progress=False)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"executor": "dask"}, "exactly one of scheduler"),
        ({"executor": "dask", "workers": 2, "scheduler": "tcp://h:8786"}, "exactly one of scheduler"),
        ({"executor": "dask", "scheduler": "h:8786"}, "must be a Dask address"),
        ({"workers": 2}, "only apply to executor = 'dask'"),
        ({"executor": "dask", "workers": 0}, "workers = 0"),
        ({"executor": "ray"}, "executor = 'ray'"),
    ],
)
def test_executor_settings_are_checked(values: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        RepertoireStageConfig.cpu(**values)


def test_unreachable_scheduler_is_a_config_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("distributed")
    monkeypatch.setattr("langqd.pipeline._executor.CONNECT_TIMEOUT_S", 0.5)
    config = RepertoireStageConfig.cpu(**TINY, executor="dask", scheduler="tcp://127.0.0.1:9")  # nothing listens
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        run_repertoire(config, out=tmp_path / "x", progress=False)
