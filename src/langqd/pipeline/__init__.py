"""The pipeline as stages on disk: one configuration and one ``run_<stage>`` function per step.

Each stage reads the previous stage's output directory and writes its own, with a
``manifest.json`` (configuration, seed, versions, SHA-256 of its inputs, times, outputs and a
summary) so that the next stage finds what it needs and an interrupted stage resumes:

====================  ==========================  ====================================================
stage                 configuration               function (inputs)
====================  ==========================  ====================================================
``repertoire``        :class:`RepertoireStageConfig`  :func:`run_repertoire` (none)
``annotate``          :class:`AnnotateStageConfig`    :func:`run_annotate` (repertoire dir)
``describe``          :class:`DescribeStageConfig`    :func:`run_describe` (annotate dir)
``train``             :class:`TrainStageConfig`       :func:`run_train` (describe dir)
``deploy``            :class:`DeployStageConfig`      :func:`run_deploy` (train dir)
``evaluate``          :class:`EvaluateStageConfig`    :func:`run_evaluate` (deploy dir)
``report``            :class:`ReportStageConfig`      :func:`run_report` (evaluate dirs)
====================  ==========================  ====================================================

Configurations are frozen pydantic models whose defaults are the paper's, with the presets
``paper()`` and ``cpu()``, read from TOML tables (:meth:`StageConfig.from_toml`) and written
back (:meth:`StageConfig.to_toml`). :data:`STAGES` maps each stage name to its configuration
class and :func:`load_config` reads one with its preset. :class:`Manifest`,
:func:`read_manifest`, :func:`require_stage` and :func:`find_upstream` read the directories,
:func:`run_world` the maze (layout and ``[env]`` settings, :class:`EnvSettings`) a run was made in
(:class:`StageRun` and :class:`StageInput` are the bookkeeping a new stage reuses); :func:`load_deployment`,
:func:`read_annotations`, :func:`read_split` and :func:`read_judgements` read their outputs;
:func:`make_backend` and :func:`probe_backend` build and check the LLM backend of a stage.
:func:`open_scoring` (:class:`ScoreStageConfig`) serves the human-scoring page of a ``deploy``
directory into a ``score`` directory, whose ``scores.jsonl`` ``run_report(human_scores=...)``
compares the judges with.
The command line (``langqd <stage> ...``) and the demo are thin layers over these functions.
"""

from __future__ import annotations

from langqd.pipeline._annotate_stage import AnnotateStageConfig, read_annotations, run_annotate
from langqd.pipeline._backend import make_backend, probe_backend
from langqd.pipeline._deploy_stage import DeployStageConfig, load_deployment, run_deploy
from langqd.pipeline._describe_stage import DescribeStageConfig, run_describe
from langqd.pipeline._evaluate_stage import EvaluateStageConfig, read_judgements, run_evaluate
from langqd.pipeline._manifest import (
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    Manifest,
    find_upstream,
    read_manifest,
    require_stage,
)
from langqd.pipeline._registry import STAGES, load_config
from langqd.pipeline._repertoire_stage import RepertoireStageConfig, run_repertoire
from langqd.pipeline._report_stage import PIPELINE_REPORT_FORMAT, ReportStageConfig, run_report
from langqd.pipeline._score_stage import ScoreStageConfig, open_scoring
from langqd.pipeline._stage_config import PRESETS, BackendSettings, StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._train_stage import read_split, run_train
from langqd.pipeline._train_stage_config import TrainStageConfig
from langqd.pipeline._world import LAYOUT_FILE, EnvSettings, GeneratorSettings, RunWorld, run_world, same_world

__all__ = [
    "LAYOUT_FILE",
    "MANIFEST_FILE",
    "MANIFEST_FORMAT",
    "PIPELINE_REPORT_FORMAT",
    "PRESETS",
    "STAGES",
    "AnnotateStageConfig",
    "BackendSettings",
    "DeployStageConfig",
    "DescribeStageConfig",
    "EnvSettings",
    "EvaluateStageConfig",
    "GeneratorSettings",
    "Manifest",
    "RepertoireStageConfig",
    "ReportStageConfig",
    "RunWorld",
    "ScoreStageConfig",
    "StageConfig",
    "StageInput",
    "StageRun",
    "TrainStageConfig",
    "find_upstream",
    "load_config",
    "load_deployment",
    "make_backend",
    "open_scoring",
    "probe_backend",
    "read_annotations",
    "read_judgements",
    "read_manifest",
    "read_split",
    "require_stage",
    "run_annotate",
    "run_deploy",
    "run_describe",
    "run_evaluate",
    "run_repertoire",
    "run_report",
    "run_train",
    "run_world",
    "same_world",
]
