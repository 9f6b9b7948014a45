"""One way to run a list of Dask tasks on any scheduler the CLI names."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator, Sequence

import dask

LOCAL = ("synchronous", "threads", "processes")


def check_scheduler(name: str) -> None:
    if name not in LOCAL and not name.startswith("tcp://"):
        raise ValueError(f"unknown scheduler {name!r}: use one of {', '.join(LOCAL)} "
                         "or tcp://HOST:PORT")


def _local_get(name: str):
    """Dask's own function for the local scheduler ``name`` (what
    ``dask.compute(scheduler=name)`` looks up by name): handed as a callable,
    dask does not first import ``distributed`` to look for a current Client
    (a third of a second of a run's start-up), which a named local
    scheduler never uses anyway."""
    if name == "synchronous":
        from dask.local import get_sync
        return get_sync
    if name == "threads":
        from dask.threaded import get
        return get
    from dask.multiprocessing import get
    return get


@contextmanager
def scheduler_context(name: str) -> Iterator[dict]:
    """Keyword arguments for ``dask.compute`` under ``name``; a tcp://
    address connects a distributed Client for the duration."""
    check_scheduler(name)
    if name.startswith("tcp://"):
        from distributed import Client

        with Client(name, set_as_default=False) as client:
            yield {"scheduler": client}
    else:
        yield {"scheduler": _local_get(name)}


def compute(tasks: Sequence, **kwargs) -> tuple:
    return dask.compute(*tasks, **kwargs)


@contextmanager
def local_cluster(workers: int) -> Iterator[str]:
    """A ``dask.distributed`` LocalCluster of ``workers`` single-threaded
    worker processes for the duration; yields its scheduler address."""
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    from distributed import LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        yield cluster.scheduler_address
