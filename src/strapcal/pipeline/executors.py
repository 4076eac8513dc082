"""Executors behind one :class:`concurrent.futures.Executor` interface.

- ``inline``: runs each task in the driver at submit time (debugging, pdb works).
- ``processes`` (default): a :class:`~concurrent.futures.ProcessPoolExecutor` with ``-j`` workers.
- ``dask``: ``distributed.Client(address).get_executor()``; without an address a local
  ``LocalCluster`` with ``-j`` single-threaded worker processes is started. dask is imported only
  here, lazily.

The runner depends only on ``submit`` and futures, never on a backend.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any, Literal

__all__ = ["EXECUTORS", "WORKER_THREAD_ENV", "ExecutorKind", "InlineExecutor", "open_executor"]

#: Thread pools of the numerical libraries, pinned to one thread in every worker process: with
#: -j workers on as many cores, each library's own pool oversubscribes the machine (two workers
#: ran at 1.2x the speed of one), and a result must not depend on how many threads summed it.
WORKER_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "POLARS_MAX_THREADS": "1",
}

ExecutorKind = Literal["inline", "processes", "dask"]
EXECUTORS: tuple[str, ...] = ("inline", "processes", "dask")


class InlineExecutor(Executor):
    """Runs every submitted call immediately in the calling thread."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:
            fut.set_exception(exc)
        return fut


@contextlib.contextmanager
def _worker_env(extra: dict[str, str] | None = None) -> Iterator[None]:
    """:data:`WORKER_THREAD_ENV` (and ``extra``) in the environment while worker processes start
    (a user's own settings win); the driver's environment is restored afterwards."""
    wanted = {**WORKER_THREAD_ENV, **(extra or {})}
    added = [name for name in wanted if name not in os.environ]
    os.environ.update({name: wanted[name] for name in added})
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


@contextlib.contextmanager
def open_executor(
    kind: ExecutorKind = "processes", *, jobs: int = 1, address: str | None = None
) -> Iterator[Executor]:
    """Yield a started executor of ``kind`` and shut it down on exit."""
    if kind == "inline":
        yield InlineExecutor()
        return
    if kind == "processes":
        # "forkserver", not "fork": the driver holds the project lock's file descriptor and may run
        # threads (rich progress, polars' pool); forking a threaded process can deadlock and would
        # hand the lock fd to workers, which outlive a killed driver. "forkserver" workers start
        # from a clean single-threaded server (cheaper than "spawn", which re-imports everything
        # per worker) and inherit nothing but what we pass.
        from multiprocessing import forkserver

        # No orphans: the server dies with the driver (it reads DRIVER_PID_ENV when it imports
        # the worker module) and each worker with the server (die_with_server), so a kill -9 of
        # the driver ends them all; the resource tracker then sees its pipe close and exits too.
        from strapcal.pipeline.worker import DRIVER_PID_ENV, die_with_server

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["polars", "strapcal.pipeline.worker"])
        # the server imports polars and numpy afresh, reading these
        with _worker_env({DRIVER_PID_ENV: str(os.getpid())}):
            forkserver.ensure_running()
        pool = ProcessPoolExecutor(
            max_workers=max(1, jobs), mp_context=ctx, initializer=die_with_server
        )
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    if kind == "dask":
        from distributed import Client, LocalCluster

        cluster = None
        if address is None:
            with _worker_env():
                cluster = LocalCluster(
                    n_workers=max(1, jobs),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=40,
                )
            client = Client(cluster)
        else:
            client = Client(address)
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return
    raise ValueError(f"unknown executor {kind!r} (choose from {', '.join(EXECUTORS)})")
