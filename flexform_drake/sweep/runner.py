"""Running a sweep: the samples not yet stored, on an Executor (Dask by default), each row stored
as it finishes; resumable.

Order of work in ``run_sweep``, so that a failing call changes nothing: every argument is checked
(spec, corner scenarios, workers, scheduler address, timeout, output location), the store is
opened and locked (a live sweep on the same output refuses the call), the cluster is reached, and
only then does the store become this sweep's (with ``overwrite``: the old rows are dropped in
one transaction). Rerunning with the same output resumes: finished sample ids are skipped; a
store written for a different spec is refused with the list of differing fields.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from flexform_drake import checks, executors
from flexform_drake.sweep.outcome import run_sample
from flexform_drake.sweep.spec import SweepSpec
from flexform_drake.sweep.store import ResultStore


@dataclasses.dataclass
class SweepReport:
    """What a call of ``run_sweep`` did."""

    output: Path
    total: int
    reused: int  # rows already on disk when the sweep started
    computed: int  # rows computed by this call
    failed: list  # sample ids whose task failed on the cluster (not written; a rerun retries them)
    run_id: str
    wall_seconds: float
    interrupted: bool = False
    notices: list = dataclasses.field(default_factory=list)  # one line each, e.g. malformed stored rows skipped

    @property
    def done(self) -> int:
        return self.reused + self.computed

    def to_dict(self) -> dict:
        return {"output": str(self.output), "total": self.total, "reused": self.reused, "computed": self.computed,
                "done": self.done, "failed": self.failed, "run_id": self.run_id,
                "wall_seconds": self.wall_seconds, "interrupted": self.interrupted, "notices": self.notices}


def run_sweep(spec: SweepSpec, output: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, overwrite: bool = False, on_row: Callable[[dict], None] | None = None,
              connect_timeout: float = executors.DEFAULT_CONNECT_TIMEOUT,
              executor: cf.Executor | None = None) -> SweepReport:
    """Runs the samples of ``spec`` not yet stored for ``output`` and stores every row as it finishes.

    Args:
        spec: the sweep. output: the table (.parquet or .csv); its store is next to it.
        workers: LocalCluster size (default: the CPU count; ignored with ``scheduler``).
        scheduler: a Dask scheduler address (tcp://HOST:PORT) instead of a LocalCluster,
            reached within ``connect_timeout`` seconds (else ConnectionError, nothing written).
        overwrite: replace the results of another spec (only once the cluster is reached).
        on_row: called with each new row. progress: a tqdm bar on stderr.
        executor: run the samples on this Executor instead of Dask (``executors.open_executor``).

    Returns:
        SweepReport. Interrupting (KeyboardInterrupt) keeps every finished row; the report then
        has ``interrupted=True``.

    Raises:
        ValueError: a bad argument, a locked or foreign output (one line, before any work).
        ConnectionError: the scheduler could not be reached.
    """
    checks.instance("spec", spec, SweepSpec, "a SweepSpec")
    workers = executors.workers_argument(workers)
    scheduler = checks.scheduler_address("scheduler", scheduler)
    connect_timeout = executors.connect_timeout_argument(connect_timeout)
    if executor is not None:
        checks.instance("executor", executor, cf.Executor, "a concurrent.futures.Executor")
    spec.validate()
    run_id = uuid.uuid4().hex[:12]
    start = time.perf_counter()
    with ResultStore(output, spec, overwrite=overwrite) as store:
        report = SweepReport(store.output, spec.total, len(store.rows), 0, [], run_id, 0.0)
        if store.malformed:
            report.notices.append(store.describe_malformed())
        todo = [k for k in range(spec.total) if k not in store.rows]
        if todo:
            where = (contextlib.nullcontext(executor) if executor is not None
                     else executors.open_executor(workers, scheduler, connect_timeout=connect_timeout))
            with where as pool:
                store.begin_run()  # the cluster is up: from here on the store is this sweep's
                try:
                    report.interrupted = _gather(pool, spec, todo, store, report, progress, on_row)
                finally:
                    store.write_table()
        else:
            store.write_table()
    report.wall_seconds = time.perf_counter() - start
    return report


def _gather(pool, spec, todo, store, report, progress, on_row) -> bool:
    """Submits the samples ``todo`` and stores each row as it completes; True if interrupted."""
    from tqdm import tqdm

    bar = tqdm(total=spec.total, initial=report.reused, unit="sample", desc="sweep", disable=not progress,
               dynamic_ncols=True)
    futures = {}
    try:
        for future in _completed(pool, spec, todo, futures):
            k = futures.pop(future)
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker: leave the sample for a rerun
                report.failed.append(k)
                bar.write(f"sample {k}: {type(exc).__name__}: {exc}")
                continue
            row["run_id"] = report.run_id
            row["finished_at"] = time.time()
            store.add(row)
            report.computed += 1
            bar.update(1)
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        for future in futures:
            future.cancel()
        return True
    finally:
        bar.close()
    return False


def _completed(pool, spec, todo, futures):
    """The futures of the samples ``todo`` as they complete; ``futures`` maps each to its sample id."""
    if isinstance(pool, executors.SerialExecutor):  # it runs a job at submit: one at a time, stored at once
        for k in todo:
            future = pool.submit(run_sample, spec.task(k))
            futures[future] = k
            yield future
        return
    for k in todo:
        futures[pool.submit(run_sample, spec.task(k))] = k
    yield from cf.as_completed(list(futures))
