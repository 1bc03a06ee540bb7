"""Running independent tasks on a local process pool or a Dask cluster.

Used by ``rfbump sweep`` and ``rfbump evaluate``: each task is a picklable
call ``fn(*args)``; results come back as they finish, with the task's index.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any


def _local(
    fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], workers: int
) -> Iterator[tuple[int, Any]]:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if workers <= 1:
        for i, t in enumerate(tasks):
            yield i, fn(*t)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(fn, *t): i for i, t in enumerate(tasks)}
        for f in as_completed(futures):
            yield futures[f], f.result()


def _dask(
    fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], address: str
) -> Iterator[tuple[int, Any]]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:
        from rfbump.errors import BackendUnavailableError

        raise BackendUnavailableError(
            "--scheduler needs Dask: pip install 'rfbump[cluster]'"
        ) from exc

    with Client(address, timeout="10s") as client:  # type: ignore[no-untyped-call]
        futures = [client.submit(fn, *t, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        for f in as_completed(futures):  # type: ignore[no-untyped-call]
            yield index[f.key], f.result()


def run_tasks(
    fn: Callable[..., Any],
    tasks: Sequence[tuple[Any, ...]],
    *,
    workers: int = 1,
    scheduler: str | None = None,
) -> Iterator[tuple[int, Any]]:
    """``(index, fn(*tasks[index]))`` for every task, in the order they finish.

    ``scheduler`` (a Dask scheduler address) runs them on that cluster;
    otherwise ``workers`` local processes (1: in this process, in order).
    """
    if scheduler:
        return _dask(fn, tasks, scheduler)
    return _local(fn, tasks, workers)
