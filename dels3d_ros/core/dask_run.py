"""Work spread over a Dask cluster: a local one of worker processes, or a running scheduler's (tcp://HOST:PORT).
Tasks carry names that say what they are; a task whose worker is lost is rerun by Dask on another."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager


def check_scheduler(scheduler: str) -> None:
    if scheduler != "local" and not scheduler.startswith("tcp://"):
        raise ValueError(f"scheduler {scheduler!r}: expected 'local' or tcp://HOST:PORT")


@contextmanager
def dask_client(scheduler: str, workers: int = 2):
    """A distributed Client on `workers` local processes of one thread each (`local`) or on the scheduler."""
    from distributed import Client, LocalCluster

    check_scheduler(scheduler)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) \
        if scheduler == "local" else None
    try:
        with Client(cluster if cluster is not None else scheduler) as client:
            yield client
    finally:
        if cluster is not None:
            cluster.close()


def dask_map(scheduler: str, workers: int, name: str) -> Callable[[Callable, Iterable], Iterator]:
    """run(fn, items): fn(item) for every item on the cluster, results as they finish; the first failure stops it
    with RuntimeError naming the item."""
    def run(fn: Callable, items: Iterable) -> Iterator:
        from distributed import as_completed

        with dask_client(scheduler, workers) as client:
            futures = {client.submit(fn, item, key=f"{name}-{item}", pure=False): item for item in items}
            for future in as_completed(futures):
                try:
                    yield future.result()
                except Exception as e:
                    raise RuntimeError(f"{name} {futures[future]} failed on the Dask workers "
                                       f"({type(e).__name__}: {e})") from None
    return run
