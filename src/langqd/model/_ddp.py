r"""Multi-process data-parallel training on CPU: DistributedDataParallel over gloo, launched by torchrun.

Run one training job over ``N`` local processes::

    python -m torch.distributed.run --standalone --nproc_per_node 2 \
        -m langqd.model._ddp --factory mypackage.jobs:make_job --out runs/ddp --preset cpu

``--factory module:function`` names a function with no arguments that returns a
:class:`DDPJob` (model, datasets, tokenizer, codec, and optionally the training config);
every process calls it, so it must build the same model and data on every rank (seed it).
Each rank then runs :meth:`langqd.model.Trainer.fit`, which notices the initialised process
group and

* wraps the model in ``DistributedDataParallel`` (rank 0's initial weights are broadcast);
* splits every global batch of ``batch_size`` trajectories over the ranks with a
  ``DistributedSampler`` (``batch_size / world_size`` each, same global order as one process);
* shards validation over the ranks and sums the criterion with ``all_reduce``;
* writes metrics and checkpoints on rank 0 only (the RNG state of every rank is gathered into
  the checkpoint, so a multi-process run resumes exactly too);
* checks at the end that every rank holds the same weights.

Each process prints one JSON line when it finishes (rank, steps, checkpoint, largest weight
difference to rank 0). Everything here also works in one process (``world_size == 1``).

``langqd train --nproc N`` builds on the helpers here: :func:`torchrun` launches the workers
through torchrun's public launcher, :func:`join_process_group` joins the group in each worker,
and :func:`weights_digest` is how every rank records its final weights.
"""

from __future__ import annotations

import argparse
import atexit
import hashlib
import importlib
import json
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import torch
import torch.distributed as dist

from langqd._core._io import read_json
from langqd.errors import ConfigError
from langqd.model._configs import TrainConfig
from langqd.model._cpu import physical_cores
from langqd.model._dist import DistContext, barrier, dist_context
from langqd.model._train_config import DDPJob
from langqd.model.training import Trainer

__all__ = ["join_process_group", "main", "process_group", "torchrun", "weights_digest"]


@contextmanager
def process_group(backend: str = "gloo") -> Iterator[DistContext]:
    """Initialise the process group from torchrun's environment (``RANK``, ``WORLD_SIZE``, ...); tear it down.

    Without those variables (a plain ``python`` run) nothing is initialised and the context is
    rank 0 of 1, so the same script runs with or without torchrun.
    """
    started = False
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ and not dist.is_initialized():
        if not dist.is_available():
            raise ConfigError("this torch build has no torch.distributed; install a build with distributed support")
        dist.init_process_group(backend=backend)
        started = True
    try:
        yield dist_context()
    finally:
        if started:
            dist.destroy_process_group()


def join_process_group(backend: str = "gloo") -> DistContext:
    """Initialise the process group from torchrun's environment for the rest of the process (left at exit).

    For a command that runs as a torchrun worker from start to end (``langqd train`` under
    torchrun); :func:`process_group` is the scoped form.
    """
    if not dist.is_available():
        raise ConfigError("this torch build has no torch.distributed; install a build with distributed support")
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
        atexit.register(dist.destroy_process_group)
    return dist_context()


def torchrun(nproc: int, module: str, args: Sequence[str]) -> tuple[int, int | None]:
    """Run ``python -m module *args`` as ``nproc`` local torchrun workers; return (status, failed rank).

    Uses torchrun's public launcher (:mod:`torch.distributed.run`) with ``--standalone
    --nproc-per-node nproc --max-restarts 0``; the workers share this process's terminal. The
    status is 0 when every worker finished, else the exit status of the first one that failed
    (and its rank); 130 when this launcher was interrupted. ``OMP_NUM_THREADS`` is set for the
    workers (physical cores / ``nproc``) unless it is set already.
    """
    from torch.distributed.elastic.multiprocessing.api import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import parse_args, run

    argv = ["--standalone", "--nproc-per-node", str(nproc), "--max-restarts", "0", "-m", module, *args]
    before = os.environ.get("OMP_NUM_THREADS")
    if before is None:  # torchrun would set 1 and warn; the Trainer shares the cores out anyway
        os.environ["OMP_NUM_THREADS"] = str(max(1, physical_cores() // nproc))
    try:
        run(parse_args(argv))  # type: ignore[no-untyped-call]
    except ChildFailedError as exc:
        rank, failure = exc.get_first_failure()
        return failure.exitcode, rank
    except (SignalException, KeyboardInterrupt):
        return 130, None
    finally:
        if before is None:
            os.environ.pop("OMP_NUM_THREADS", None)
    return 0, None


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 of a model's state dict (names, dtypes, shapes, bytes; in name order): equal digest, equal weights."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        value = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{value.dtype}|{tuple(value.shape)}|".encode())
        digest.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _load_factory(spec: str) -> Callable[[], DDPJob]:
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"--factory must look like 'package.module:function', got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"cannot import the factory module {module_name!r}: {exc}; check PYTHONPATH") from exc
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ConfigError(f"{module_name!r} has no callable {attr!r}; --factory must name a function")
    return factory  # type: ignore[no-any-return]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m torch.distributed.run --nproc_per_node N -m langqd.model._ddp",
        description="Train a LanguageBDTransformer with DistributedDataParallel (gloo, CPU).",
    )
    parser.add_argument("--factory", required=True, help="module:function returning a DDPJob")
    parser.add_argument("--out", required=True, type=Path, help="output directory (checkpoints, metrics)")
    parser.add_argument("--preset", choices=("cpu", "paper"), default="cpu", help="TrainConfig preset")
    parser.add_argument("--config", type=Path, default=None, help="TrainConfig as a JSON file (overrides --preset)")
    parser.add_argument("--backend", default="gloo", help="torch.distributed backend (gloo on CPU)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on rank 0")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The torchrun entry point; returns the process exit status."""
    args = _parser().parse_args(argv)
    with process_group(args.backend) as ctx:
        job = _load_factory(args.factory)()
        if not isinstance(job, DDPJob):
            raise ConfigError(f"the factory {args.factory!r} must return a DDPJob, got {type(job).__name__}")
        if args.config is not None:
            config = TrainConfig.model_validate(read_json(args.config, what="training config"))
        elif job.config is not None:
            config = job.config
        else:
            config = TrainConfig.paper() if args.preset == "paper" else TrainConfig.cpu()
        result = Trainer(config).fit(
            job.model,
            job.train_dataset,
            job.val_dataset,
            args.out,
            tokenizer=job.tokenizer,
            codec=job.codec,
            progress=not args.no_progress,
        )
        report = {
            "rank": ctx.rank,
            "world_size": ctx.world_size,
            "steps": result.history[-1].step if result.history else 0,
            "checkpoint": str(result.checkpoint),
            "best_val_loss": result.best_val_loss,
            "replica_max_abs_diff": result.replica_max_abs_diff,
        }
        for rank in range(ctx.world_size):  # one whole line per rank, in rank order (they share stdout)
            if rank == ctx.rank:
                print(json.dumps(report), flush=True)
            barrier(ctx)
    return 0


if __name__ == "__main__":  # pragma: no cover - exercised through torchrun in tests/model/test_ddp.py
    sys.exit(main())
