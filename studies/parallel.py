"""Run many independent runs: inline, on a local process pool, or on a Dask cluster.

Dask's Client serves as a concurrent.futures executor, so one code path serves every backend;
results are put back in submission order, so the tables do not depend on the backend or on the
number of jobs.

Every run gets one BLAS thread (threadpoolctl): a run's matrices are small, and OpenBLAS's own
thread pool would otherwise keep a second core busy spinning, so that one job looked like 1.8 cores
and two jobs contended for the same cores (docs/studies.md, "Parallel runs").
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TypeVar

from threadpoolctl import threadpool_limits
from tqdm import tqdm

from ridelog.errors import RidelogError

T = TypeVar("T")
R = TypeVar("R")


class InlineExecutor(cf.Executor):
    """Runs each task when it is submitted (one job, no processes)."""

    def submit(self, fn, /, *args, **kwargs):
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller through the future
            future.set_exception(exc)
        return future


def one_blas_thread() -> None:
    """Pool-worker initializer: limit the BLAS libraries of this process to one thread."""
    threadpool_limits(limits=1, user_api="blas")


@contextmanager
def executor(jobs: int = 1, scheduler: str | None = None) -> Iterator[cf.Executor]:
    """An executor for `jobs` local processes, or for the Dask scheduler at `scheduler`."""
    if scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise RidelogError(
                f"--scheduler {scheduler}: Dask is not installed (install it with: pip install 'ridelog[dask]')") from None
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise RidelogError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
        with client:
            client.run(one_blas_thread)  # the workers there now; workers joining later keep their own
            yield client.get_executor()
    elif jobs <= 1:
        with threadpool_limits(limits=1, user_api="blas"):
            yield InlineExecutor()
    else:
        import multiprocessing

        # fork where there is one: workers start at once with ridelog already imported (spawn would
        # re-import numpy, scipy, pandas and rerun in every worker, seconds per study)
        # forked workers inherit the parent's BLAS thread setting, so it is set once, here (the
        # initializer's library scan costs each spawned worker tens of milliseconds)
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        with threadpool_limits(limits=1, user_api="blas"), cf.ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context(method),
            initializer=None if method == "fork" else one_blas_thread,
        ) as pool:
            yield pool


def map_ordered(
    fn: Callable[[T], R], items: Sequence[T], pool: cf.Executor, desc: str = "runs", progress: bool | None = None
) -> list[R]:
    """fn over items on the pool, with a progress bar; results in the order of items."""
    futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
    results: list = [None] * len(items)
    with tqdm(total=len(items), desc=desc, unit="run", disable=None if progress is None else not progress, leave=False) as bar:
        for future in cf.as_completed(futures):
            results[futures[future]] = future.result()
            bar.update(1)
    return results
