"""``qd.run(..., executor=...)``: a process pool or a Dask Client gives the repertoire of the local run."""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from langqd.errors import ConfigError
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, as_executor, evaluate_genomes, run

CFG = NoveltySearchConfig(pop_size=8, offspring=8, k=3, archive_add=2, generations=3)


def _same(a: Repertoire, b: Repertoire) -> None:
    for name in ("genomes", "observations", "actions", "poses", "generation", "novelty"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.fixture(scope="module")
def local() -> Repertoire:
    return run(NoveltySearch(CFG, seed=3), progress=False).repertoire


def test_executor_gives_the_local_repertoire(local: Repertoire) -> None:
    with ThreadPoolExecutor(2) as pool:
        _same(run(NoveltySearch(CFG, seed=3), progress=False, executor=pool).repertoire, local)


def test_dask_client_gives_the_local_repertoire(local: Repertoire) -> None:
    """A 2-worker LocalCluster (threads, processes=False: starts in about a second) passed as the Client itself."""
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, processes=False, threads_per_worker=1, dashboard_address=None, silence_logs=True
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        assert as_executor(client) is not None
        result = run(NoveltySearch(CFG, seed=3), progress=False, executor=client)
        chunked = evaluate_genomes(result.repertoire.genomes[:3], executor=client)  # evaluate_genomes takes it too
    _same(result.repertoire, local)
    np.testing.assert_array_equal(chunked.poses, evaluate_genomes(result.repertoire.genomes[:3]).poses)


def test_executor_errors() -> None:
    with pytest.raises(ConfigError, match=r"dask\.distributed\.Client"):
        run(NoveltySearch(CFG, seed=0), progress=False, executor=object())
    with ThreadPoolExecutor(1) as pool, pytest.raises(ConfigError, match="not both"):
        run(NoveltySearch(CFG, seed=0), progress=False, executor=pool, evaluate=functools.partial(evaluate_genomes))
    assert as_executor(None) is None


def test_dask_client_gives_the_local_route_repertoire() -> None:
    """descriptor="route" scores rollouts after evaluation, so a Dask cluster gives the local repertoire too."""
    distributed = pytest.importorskip("distributed")
    config = CFG.model_copy(update={"descriptor": "route", "route_points": 3})
    local = run(NoveltySearch(config, seed=3), progress=False).repertoire
    assert not np.array_equal(local.novelty, run(NoveltySearch(CFG, seed=3), progress=False).repertoire.novelty)
    with (
        distributed.LocalCluster(
            n_workers=2, processes=False, threads_per_worker=1, dashboard_address=None, silence_logs=True
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        _same(run(NoveltySearch(config, seed=3), progress=False, executor=client).repertoire, local)
