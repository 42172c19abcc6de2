"""Where independent jobs run: one ``concurrent.futures.Executor`` abstraction for the sweep and
the reachable multistart (plain Python + Dask; no Drake, no argparse).

``open_executor(workers=..., scheduler=..., kind=...)`` is a context manager yielding an
Executor; its futures are standard ``concurrent.futures.Future`` objects, so callers use
``executor.submit`` / ``concurrent.futures.as_completed`` whatever runs the jobs:

- ``kind="dask"`` (default with a ``scheduler``): Dask distributed via ``client.get_executor()``,
  on a new LocalCluster of ``workers`` single-threaded processes, or on an existing scheduler
  (``tcp://HOST:PORT``) reached within ``connect_timeout`` seconds;
- ``kind="process"``: a ``ProcessPoolExecutor`` of ``workers`` processes (spawned, one BLAS thread);
- ``kind="serial"`` (or ``workers == 1`` with ``kind="process"``): ``SerialExecutor``, every job in
  this process at submit time (deterministic, no pickling, for tests and small jobs).

Functions and their arguments must be picklable for "dask" and "process". Everything that can
be wrong with the arguments (scheme of the scheduler address, worker count, timeout) raises a
one-line ValueError before any process starts; a scheduler that cannot be reached raises
``ConnectionError`` naming the address, after at most ``connect_timeout`` seconds.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import os
import threading
from collections.abc import Iterator

from flexform_drake import checks

DEFAULT_CONNECT_TIMEOUT = 10.0  # s to reach a scheduler before giving up
HANDSHAKE_GRACE = 2.0  # s beyond the timeout for the scheduler's answer (see _connect_client)
MAX_CONNECT_TIMEOUT = 3600.0  # s
MAX_WORKERS = 1024  # processes of a LocalCluster or pool on this machine
KINDS = ("dask", "process", "serial")
THREAD_ENVIRONMENT = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# Background work of a LocalCluster (event-loop ticks, system and memory monitors, work stealing)
# took ~13 % of one core on the 2-core machine even when idle, and the workers' statistical
# profiler (a thread sampling the task's stack every 10 ms) slowed each sample by ~20 %. Sweep
# tasks are uniform and queued by the scheduler, so these settings cost nothing.
LOCAL_CLUSTER_CONFIG = {"distributed.admin.system-monitor.interval": "2s",
                        "distributed.admin.tick.interval": "200ms",
                        "distributed.worker.memory.monitor-interval": "1s",
                        "distributed.worker.profile.enabled": False,
                        "distributed.scheduler.work-stealing": False}


class SerialExecutor(cf.Executor):
    """An Executor that runs each job in this process when it is submitted."""

    def __init__(self):
        self._shutdown = False
        self._lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:
        with self._lock:
            if self._shutdown:
                raise RuntimeError("cannot schedule new futures after shutdown")
        future = cf.Future()
        future.set_running_or_notify_cancel()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future, like a pool would
            if isinstance(exc, KeyboardInterrupt):
                raise
            future.set_exception(exc)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._shutdown = True


def limit_threads() -> None:
    """One BLAS/OpenMP thread per process (for pool workers; LocalCluster workers get it at spawn)."""
    for key, value in THREAD_ENVIRONMENT.items():
        os.environ.setdefault(key, value)


def _connect_client(scheduler: str, timeout: float):
    """A Client connected to ``scheduler`` within ``timeout`` s, else ConnectionError (one line).

    Dask's own ``timeout`` bounds reaching the address, not its handshake: a server that accepts
    the connection and never answers (not a Dask scheduler) would hang it for ever. So the Client
    is made in a daemon thread and given up on after the deadline (the thread is left to the OS).
    """
    from distributed import Client

    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # the one-line error below says it; no log lines on stderr
    outcome: dict = {}

    def make():
        try:
            outcome["client"] = Client(scheduler, timeout=timeout, set_as_default=False)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller below
            outcome["error"] = exc

    thread = threading.Thread(target=make, name="flexform-connect", daemon=True)
    try:
        thread.start()
        thread.join(timeout + HANDSHAKE_GRACE)
    finally:
        quiet.setLevel(level)
    if thread.is_alive():
        raise ConnectionError(f"scheduler: {scheduler} accepted the connection but did not answer as a Dask "
                              f"scheduler within {timeout + HANDSHAKE_GRACE:g} s")
    exc = outcome.get("error")
    if isinstance(exc, (OSError, TimeoutError)):
        raise ConnectionError(f"scheduler: cannot reach {scheduler} within {timeout:g} s "
                              f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    if exc is not None:
        raise exc
    return outcome["client"]


def workers_argument(workers) -> int | None:
    """``workers`` through ``checks``: None (the CPU count) or a process count in 1..MAX_WORKERS."""
    return None if workers is None else checks.positive_int("workers", workers, high=MAX_WORKERS)


def connect_timeout_argument(seconds) -> float:
    """``connect_timeout`` through ``checks``: seconds in (0, MAX_CONNECT_TIMEOUT]."""
    return checks.positive("connect_timeout", seconds, high=MAX_CONNECT_TIMEOUT, unit="s")


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None, *,
                connect_timeout: float = DEFAULT_CONNECT_TIMEOUT):
    """A Dask ``Client``: to ``scheduler`` or to a new LocalCluster of ``workers`` single-threaded
    worker processes (default: the number of CPUs). Closed (with its cluster) on exit."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ValueError(f"Dask is not installed ({exc}); install the sweep extra: pip install "
                         "'flexform-drake[sweep]'") from None

    workers = workers_argument(workers)
    scheduler = checks.scheduler_address("scheduler", scheduler)
    connect_timeout = connect_timeout_argument(connect_timeout)
    if scheduler is not None:
        client = _connect_client(scheduler, connect_timeout)
        try:
            yield client
        finally:
            client.close()
        return
    workers = workers or os.cpu_count() or 1
    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    environ.update(THREAD_ENVIRONMENT)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ, **LOCAL_CLUSTER_CONFIG}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster, set_as_default=False)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


@contextlib.contextmanager
def open_executor(workers: int | None = None, scheduler: str | None = None, *, kind: str = "dask",
                  connect_timeout: float = DEFAULT_CONNECT_TIMEOUT) -> Iterator[cf.Executor]:
    """An Executor for independent jobs (see the module docstring); shut down on exit.

    Args:
        workers: processes (default: the number of CPUs); ignored with ``scheduler``.
        scheduler: a Dask scheduler address (only with kind "dask").
        kind: "dask", "process" or "serial".
        connect_timeout: seconds to reach ``scheduler``.
    """
    checks.choice("kind", kind, KINDS)
    workers = workers_argument(workers)
    if scheduler is not None and kind != "dask":
        raise ValueError(f"scheduler: only with kind 'dask', got kind {kind!r}")
    if kind == "serial" or (kind == "process" and workers == 1):
        with SerialExecutor() as executor:
            yield executor
    elif kind == "process":

        with cf.ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1,
                                    mp_context=multiprocessing.get_context("spawn"),
                                    initializer=limit_threads) as executor:
            yield executor
    else:
        with dask_client(workers, scheduler, connect_timeout=connect_timeout) as client:
            executor = client.get_executor(pure=False)
            try:
                yield executor
            finally:
                executor.shutdown(wait=False)  # cancels what has not finished (e.g. on Ctrl-C)
