"""Where tiles run: in this process, in a local process pool, or on a Dask cluster.

The same task function runs everywhere; at most IN_FLIGHT_PER_WORKER tiles per worker are
in flight, which bounds the parent's memory to a few tiles' arrays. `dask.distributed`
is an optional import, needed only when a Dask address is given.

What this module does not do: it knows nothing of alpha shapes beyond the job tuples of
`tiling.tile_jobs` it hands to the task.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.alpha.tiling import Job
from crackwatch.drivers.errors import InputError

# Tiles in flight per worker: enough to keep workers busy while bounding the parent's
# memory to a few tiles' arrays instead of all of them.
IN_FLIGHT_PER_WORKER = 2

# Seconds to wait for a Dask scheduler before calling its address bad.
DASK_CONNECT_TIMEOUT_S = 10.0

ResultT = TypeVar("ResultT")


@dataclass(frozen=True, eq=False)
class TileRunner:
    """Where tiles run: this process (`pool` and `client` None), a process pool, or Dask."""

    n_workers: int
    pool: ProcessPoolExecutor | None = None
    client: Any = None

    def run(
        self, task: Callable[..., ResultT], jobs: Iterator[Job], args: tuple[Any, ...]
    ) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
        """(region indices, task(points, bounds, axes, *args)) per tile, as they complete."""
        if self.client is not None:
            return run_dask(task, jobs, args, self.client)
        if self.pool is None:
            return ((idx, task(p, bounds, axes, *args)) for idx, p, bounds, axes in jobs)
        return run_pool(task, jobs, args, self.pool, self.n_workers)


@contextlib.contextmanager
def tile_runner(n_workers: int, dask_address: Any = None) -> Iterator[TileRunner]:
    """A `TileRunner` for `workers` / `dask_address` as `alpha_shape` takes them.

    The pool's workers are started at once (they import while the parent validates and
    plans) from a forkserver that has this package imported, so a worker starts with it.
    """
    if dask_address is not None:
        client, own = dask_client(dask_address)
        try:
            yield TileRunner(n_workers, client=client)
        finally:
            if own:
                client.close()
        return
    if n_workers == 1:
        yield TileRunner(1)
        return
    # forkserver, not fork: a forked worker would inherit (and keep resident) the parent's
    # whole cloud and any threads it runs; the server starts workers from a clean process.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["__main__", "crackwatch.daemon.alpha.tiled"])
    with ProcessPoolExecutor(max_workers=n_workers, mp_context=context) as pool:
        for _ in range(n_workers):
            pool.submit(int)
        yield TileRunner(n_workers, pool=pool)


def run_pool(
    task: Callable[..., ResultT],
    jobs: Iterator[Job],
    args: tuple[Any, ...],
    pool: ProcessPoolExecutor,
    n_workers: int,
) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
    """Tiles through a process pool, at most IN_FLIGHT_PER_WORKER per worker at a time."""
    limit = IN_FLIGHT_PER_WORKER * n_workers
    pending: dict[Future[ResultT], npt.NDArray[np.intp]] = {}
    for idx, tile_pts, bounds, axes in jobs:
        pending[pool.submit(task, tile_pts, bounds, axes, *args)] = idx
        while len(pending) >= limit:
            yield from drain(pending)
    while pending:
        yield from drain(pending)


def drain(
    pending: dict[Future[ResultT], npt.NDArray[np.intp]],
) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
    """The results of the futures done first, removed from `pending`."""
    done, _ = wait(pending, return_when=FIRST_COMPLETED)
    for fut in done:
        yield pending.pop(fut), fut.result()


def run_dask(
    task: Callable[..., ResultT], jobs: Iterator[Job], args: tuple[Any, ...], client: Any
) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
    """Tiles on a Dask cluster: the same task function, futures bounded like the pool."""
    from distributed import as_completed

    limit = IN_FLIGHT_PER_WORKER * max(1, len(client.scheduler_info().get("workers", {})))
    indices: dict[Any, npt.NDArray[np.intp]] = {}
    queue = as_completed()
    for idx, tile_pts, bounds, axes in jobs:
        fut = client.submit(task, client.scatter(tile_pts), bounds, axes, *args, pure=False)
        indices[fut] = idx
        queue.add(fut)
        while len(indices) >= limit:
            done = next(queue)
            yield indices.pop(done), done.result()
    for done in queue:
        yield indices.pop(done), done.result()


def dask_client(address: Any) -> tuple[Any, bool]:
    """A `distributed.Client` for an address (or the client given) and whether we own it.

    Raises:
        InputError: dask.distributed is not installed, or no scheduler answers at the
            address within DASK_CONNECT_TIMEOUT_S.
    """
    try:
        from distributed import Client
    except ImportError as exc:
        raise InputError(
            "alpha_shape: dask_address needs dask.distributed (pip install 'dask[distributed]')"
        ) from exc
    if isinstance(address, Client):
        return address, False
    try:
        return Client(address, timeout=DASK_CONNECT_TIMEOUT_S), True
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"dask scheduler {address!r}: cannot connect ({detail})") from None
