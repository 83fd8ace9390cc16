"""CPU topology: how many torch threads a training run uses (one per physical core by default)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

__all__ = ["physical_cores", "torch_threads"]


def physical_cores() -> int:
    """Physical CPU cores this process may run on (hyper-threads counted once).

    Reads Linux's CPU topology for the CPUs in the process's affinity mask; elsewhere falls
    back to the number of usable logical CPUs. One compute thread per physical core is the
    usual sweet spot for matmul-bound work: a second thread on a hyper-thread sibling shares
    the same vector units and mostly adds contention.
    """
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)
    cores: set[tuple[str, str]] = set()
    for cpu in cpus:
        topo = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            cores.add(((topo / "physical_package_id").read_text().strip(), (topo / "core_id").read_text().strip()))
        except OSError:
            cores.add((f"cpu{cpu}", ""))
    return max(1, len(cores) or len(cpus))


@contextmanager
def torch_threads(num_threads: int | None, *, processes: int = 1) -> Iterator[int]:
    """Run the block with ``num_threads`` torch threads (None: physical cores / ``processes``); restore after.

    Yields the number of threads set.
    """
    threads = num_threads if num_threads is not None else max(1, physical_cores() // max(1, processes))
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield threads
    finally:
        torch.set_num_threads(previous)
