"""Where the trials of a campaign run: a :class:`concurrent.futures.Executor` chosen by a spec (docs/executors.md).

Specs (:data:`EXECUTOR_SPECS`):

- ``"process"`` (default): a local :class:`~concurrent.futures.ProcessPoolExecutor` with the *spawn* start
  method (a fresh interpreter per worker: PyBullet clients and OpenCV state are never forked);
  ``workers`` processes (default: the CPU count). Workers ignore SIGINT, so Ctrl-C reaches the parent only,
  which cancels what is pending, ends the workers (SIGTERM) and keeps what is written. Each worker runs
  one BLAS / OpenMP thread (:data:`SINGLE_THREAD_ENV`) and one OpenCV thread: the parallelism is the processes'.
- ``"dask-local"``: a Dask ``distributed.LocalCluster`` on 127.0.0.1 (processes, one thread per worker,
  ``workers`` workers, no dashboard) and ``client.get_executor()``.
- ``"dask://HOST:PORT"``: a running Dask scheduler (``distributed.Client("HOST:PORT").get_executor()``); its
  workers must have this package installed. ``workers`` is ignored (the cluster decides).
- ``"serial"``: every task runs in the calling process when submitted (debugging, tests).

Tasks submitted to these executors carry plain data only; each worker process builds its own PyBullet
testbed lazily (:func:`vispos.studies.campaign.runner.worker_state`).
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

__all__ = [
    "DASK_PREFIX",
    "EXECUTOR_SPECS",
    "SINGLE_THREAD_ENV",
    "SerialExecutor",
    "check_spec",
    "default_workers",
    "open_executor",
]

EXECUTOR_SPECS = ("process", "dask-local", "dask://HOST:PORT", "serial")
DASK_PREFIX = "dask://"
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of the process-pool workers: one BLAS / OpenMP thread each (what Dask's nanny sets for its
workers too). Measured here: with the libraries' default thread pools two overhead-campaign workers ran no faster
than one (22 trials/s either way: their idle threads spin); with one thread each, 22.6 -> 44.9 trials/s."""


class SerialExecutor(Executor):
    """Runs each submitted call at once in the calling process; its future is already done."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # KeyboardInterrupt and SystemExit propagate to the caller
            future.set_exception(exc)
        return future


def default_workers() -> int:
    """Workers when none are asked for: the CPU count."""
    return max(os.cpu_count() or 1, 1)


def check_spec(spec: str, workers: int | None = None) -> None:
    """Raise ValueError for an unknown executor spec, a malformed ``dask://HOST:PORT``, a Dask spec without Dask's
    ``distributed`` installed (the optional ``dask`` extra) or ``workers`` < 1."""
    if workers is not None and int(workers) < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if spec in ("process", "serial"):
        return
    if spec != "dask-local":
        if not (isinstance(spec, str) and spec.startswith(DASK_PREFIX)):
            raise ValueError(f"unknown executor {spec!r}; use one of {', '.join(EXECUTOR_SPECS)}")
        host, _, port = spec[len(DASK_PREFIX) :].rpartition(":")
        if not (host and port.isdigit()):
            raise ValueError(f"executor {spec!r}: a Dask scheduler is given as dask://HOST:PORT")
    if importlib.util.find_spec("distributed") is None:
        raise ValueError(
            f"executor {spec!r} needs Dask's distributed package, which is not installed: "
            "pip install 'vispos[dask]' (the README's make targets install it)"
        )


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """While open, processes started from here inherit :data:`SINGLE_THREAD_ENV` (the pool's workers are spawned
    on demand, inside the block); the previous environment is restored on exit."""
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _ignore_sigint() -> None:
    """Process-pool worker initialiser: Ctrl-C is the parent's business."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the pending tasks and end the workers now: the tasks already handed to a worker would otherwise
    run to the end before the interpreter can exit (their results are not wanted any more). The pool's call
    queue is told not to wait for its feeder thread at exit: a task (tens of kB, the scenario text) that thread
    was writing when the workers ended fills the pipe nobody reads any more, and joining it would hang the
    process after Ctrl-C (multiprocessing.Queue.cancel_join_thread)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    call_queue = getattr(pool, "_call_queue", None)
    if call_queue is not None:  # before the shutdown: its manager thread joins the feeder too
        call_queue.cancel_join_thread()
    pool.shutdown(wait=False, cancel_futures=True)
    for process in workers:
        if process.is_alive():
            process.terminate()


@contextlib.contextmanager
def open_executor(spec: str = "process", workers: int | None = None) -> Iterator[Executor]:
    """The executor of ``spec`` (module docstring) with ``workers`` workers, shut down on exit.

    On a normal exit the executor waits for its running tasks; when the block raises (e.g. Ctrl-C), pending
    tasks are cancelled and the executor is shut down without waiting. ValueError for a bad spec."""
    check_spec(spec, workers)
    n = default_workers() if workers is None else int(workers)
    if spec == "serial":
        yield SerialExecutor()
        return
    if spec == "process":
        with _single_threaded_children():
            pool = ProcessPoolExecutor(
                max_workers=n, mp_context=multiprocessing.get_context("spawn"), initializer=_ignore_sigint
            )
            try:
                yield pool
            except BaseException:
                _stop(pool)
                raise
            pool.shutdown(wait=True)
        return
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if spec == "dask-local":
            cluster = stack.enter_context(
                LocalCluster(
                    host="127.0.0.1",
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(Client(cluster))
        else:
            client = stack.enter_context(Client(spec[len(DASK_PREFIX) :]))
        executor = client.get_executor(pure=False)
        try:
            yield executor
        except BaseException:
            executor.shutdown(wait=False)
            raise
        executor.shutdown(wait=True)
