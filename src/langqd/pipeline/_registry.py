"""The stages by name: :data:`STAGES` and :func:`load_config`."""

from __future__ import annotations

import os
from collections.abc import Mapping

from langqd.errors import ConfigError
from langqd.pipeline._annotate_stage import AnnotateStageConfig
from langqd.pipeline._deploy_stage import DeployStageConfig
from langqd.pipeline._describe_stage import DescribeStageConfig
from langqd.pipeline._evaluate_stage import EvaluateStageConfig
from langqd.pipeline._repertoire_stage import RepertoireStageConfig
from langqd.pipeline._report_stage import ReportStageConfig
from langqd.pipeline._stage_config import StageConfig, register_table_lister
from langqd.pipeline._train_stage_config import TrainStageConfig

__all__ = ["STAGES", "known_tables", "load_config"]

#: Every stage's configuration class, by stage name, in pipeline order.
STAGES: Mapping[str, type[StageConfig]] = {
    cls.stage: cls
    for cls in (
        RepertoireStageConfig,
        AnnotateStageConfig,
        DescribeStageConfig,
        TrainStageConfig,
        DeployStageConfig,
        EvaluateStageConfig,
        ReportStageConfig,
    )
}


def known_tables() -> dict[str, str]:
    """Every top-level TOML table a stage reads (``repertoire``, ``env``, ...) with that stage, in pipeline order."""
    return {table: stage for stage, cls in STAGES.items() for table in cls.tables()}


register_table_lister(known_tables)


def load_config(stage: str, path: str | os.PathLike[str] | None = None, *, preset: str | None = None) -> StageConfig:
    """The configuration of ``stage``: the ``[stage]`` table of the TOML file ``path`` over ``preset``.

    Without ``path`` it is the preset itself (None: the defaults, the paper's). Raises
    :class:`~langqd.errors.ConfigError` for an unknown stage or preset, an unreadable file,
    a file with no table the stage reads or with a table no stage reads (see
    :meth:`StageConfig.from_toml`), and any invalid value (naming the field, the value and
    what is allowed).
    """
    if stage not in STAGES:
        raise ConfigError(f"unknown stage {stage!r}; choose one of {list(STAGES)}")
    cls = STAGES[stage]
    if path is None:
        return cls.from_preset(preset)
    return cls.from_toml(path, preset=preset)
