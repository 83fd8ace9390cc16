"""``langqd train --nproc N``: the train stage as N data-parallel processes (DDP over gloo, launched by torchrun).

Two halves:

* the *launcher* (:func:`launch_train`, in the ``langqd`` process the user started): checks
  what it can before any work (:func:`check_processes`), then runs torchrun's public launcher
  (:mod:`torch.distributed.run`, the code behind the ``torchrun`` command) with
  ``--standalone --nproc-per-node N -m langqd train ...`` and the user's other arguments;
* the *workers* (:func:`join_torchrun`, in each process torchrun started): join the process
  group torchrun describes in the environment (``RANK``, ``WORLD_SIZE``, ...), and then run
  :func:`~langqd.pipeline.run_train` as usual, which is rank-aware: rank 0 prepares the stage
  directory, fits and saves the tokenizer and the action codec, the others wait and load
  them, every rank trains its share of each global batch (the
  :class:`~langqd.model.Trainer` or, for ``model = "steering"``, the
  :class:`~langqd.model.SteeringTrainer` under ``DistributedDataParallel``), rank 0 writes the
  checkpoints and the manifest, and every rank records the digest of its final weights in
  ``ranks/rank-R.json``.

Because the workers are the ``langqd`` command itself, ``torchrun --nproc-per-node N -m langqd
train ...`` (or several machines with ``--nnodes`` and a rendezvous endpoint, the run
directory on a shared filesystem) is the same public entry point without the launcher.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from langqd._core._io import read_json
from langqd.errors import ConfigError

if TYPE_CHECKING:
    from langqd.model import LanguageBDTransformer, SteeringModel
    from langqd.model._dist import DistContext
    from langqd.pipeline._train_stage_config import TrainStageConfig

__all__ = [
    "check_processes",
    "join_torchrun",
    "launch_train",
    "launched_by_torchrun",
    "stage_processes",
    "write_rank_report",
]

#: Where each rank of a data-parallel train stage records its final weights (``rank-R.json``).
RANKS_DIR = "ranks"


def launched_by_torchrun(environ: Mapping[str, str] | None = None) -> bool:
    """Whether this process is a worker that torchrun started (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR`` set)."""
    env = os.environ if environ is None else environ
    return all(key in env for key in ("RANK", "WORLD_SIZE", "MASTER_ADDR"))


def _checkpoint_processes(run_dir: Path) -> int | None:
    """How many processes wrote the latest resumable checkpoint under ``run_dir`` (None: no checkpoint)."""
    from langqd.model._run_dir import STATE_JSON, latest_checkpoint

    found = latest_checkpoint(run_dir)
    if found is None:
        return None
    document = read_json(found / STATE_JSON, what="training state")
    return int(document.get("world_size", 1)) if isinstance(document, dict) else None


def _complete(out: Path) -> bool:
    """Whether ``out`` holds a complete stage (a resume then does nothing, with any number of processes)."""
    from langqd.errors import FormatError
    from langqd.pipeline._manifest import read_manifest

    try:
        return read_manifest(out).complete
    except FormatError:
        return False


def check_processes(config: TrainStageConfig, nproc: int, *, out: Path, resume: bool) -> None:
    """Refuse, before any work, a ``--nproc`` the train stage cannot run with (:class:`ConfigError`).

    ``nproc`` must be >= 1; more than one process needs a global batch the processes divide
    (``[train.trainer] batch_size`` for the transformer, ``[train.steering_trainer] n_traj`` for
    the steering policy); ``--resume`` of an unfinished training that has checkpoints needs the
    number of processes that wrote them.
    """
    if isinstance(nproc, bool) or not isinstance(nproc, int) or nproc < 1:
        raise ConfigError(f"--nproc must be an integer >= 1 (the number of training processes), got {nproc!r}")
    if nproc > 1:
        if config.model == "steering":
            table, field, what = "steering_trainer", "n_traj", "(description, trajectory) slots"
            batch = config.steering_trainer.n_traj
        else:
            table, field, what = "trainer", "batch_size", "trajectories"
            batch = config.trainer.batch_size
        if batch % nproc:
            raise ConfigError(
                f"--nproc {nproc}: [train.{table}] {field} = {batch} is not divisible by {nproc}; every process "
                f"takes {field} / nproc {what} of each global batch (choose --nproc among the divisors "
                f"of {batch}, or another {field})"
            )
    if resume and out.is_dir() and not _complete(out):
        written = _checkpoint_processes(out / "run")
        if written is not None and written != nproc:
            raise ConfigError(
                f"cannot resume {out}: its training checkpoints were written by {written} process"
                f"{'es' if written != 1 else ''}, this run has {nproc}; resume with --nproc {written} "
                "(the data order and the random streams depend on it) or use a new output directory"
            )


def _worker_args(args: argparse.Namespace) -> list[str]:
    """The ``langqd train ...`` arguments of every worker: the user's own, without ``--nproc``."""
    argv = ["train", "--descriptions", str(args.descriptions), "--out", str(args.out), "--seed", str(args.seed)]
    if getattr(args, "repertoire", None) is not None:
        argv += ["--repertoire", str(args.repertoire)]
    if args.config is not None:
        argv += ["--config", str(args.config)]
    if args.preset is not None:
        argv += ["--preset", str(args.preset)]
    if args.resume:
        argv.append("--resume")
    if args.quiet:
        argv.append("--quiet")
    return argv


def launch_train(args: argparse.Namespace, nproc: int) -> int:
    """Run ``langqd train`` (the arguments in ``args``) as ``nproc`` torchrun workers; return the exit status.

    The status is the first failed worker's (2: configuration, 1: failure, 130: interrupted),
    0 when every worker finished. The workers share this terminal: rank 0 shows the progress
    and the summary, a failing worker prints its own error line.
    """
    from langqd.model._ddp import torchrun

    status, rank = torchrun(nproc, "langqd", _worker_args(args))
    if status == 130:
        print("\ninterrupted: run again with --resume (and the same --nproc) to continue", file=sys.stderr)
    elif status not in (0, 1, 2):
        print(f"langqd: error: training process {rank} ended with status {status}", file=sys.stderr)
        return 1
    return status


def join_torchrun(args: argparse.Namespace, backend: str = "gloo") -> None:
    """In a torchrun worker: join the process group (left at exit); ranks > 0 run quietly.

    ``--nproc`` is refused here: torchrun's ``--nproc-per-node`` already chose the processes.
    """
    if args.nproc != 1:
        raise ConfigError(
            f"--nproc {args.nproc} inside torchrun: torchrun's --nproc-per-node already started the processes; "
            "leave --nproc out of the worker command"
        )
    from langqd.model._ddp import join_process_group

    if not join_process_group(backend).is_main:
        args.quiet = True  # one progress bar and one summary: rank 0's


def stage_processes() -> DistContext:
    """Where this process stands in the training job (rank 0 of 1 without a process group).

    Every rank calls it after checking the stage directory and before rank 0 writes into it,
    so it also waits for every rank (a barrier).
    """
    from langqd.model._dist import barrier, dist_context

    ctx = dist_context()
    barrier(ctx)
    return ctx


def write_rank_report(
    folder: Path, ctx: DistContext, model: LanguageBDTransformer | SteeringModel, **extra: Any
) -> str:
    """Write ``ranks/rank-R.json`` (rank, world size, weight digest, ``extra``) for this rank; return the digest."""
    from langqd._core._io import atomic_write_json
    from langqd.model._ddp import weights_digest

    digest = weights_digest(model)
    (folder / RANKS_DIR).mkdir(parents=True, exist_ok=True)
    report = {"rank": ctx.rank, "world_size": ctx.world_size, "weights_sha256": digest, **extra}
    atomic_write_json(folder / RANKS_DIR / f"rank-{ctx.rank}.json", report)
    return digest
