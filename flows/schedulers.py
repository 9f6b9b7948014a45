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
        yield {"scheduler": name}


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
