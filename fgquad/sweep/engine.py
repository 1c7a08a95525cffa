"""The distributed engine under a sweep: Dask distributed (docs/sweep.md says why not Ray).

``cluster(address, workers)`` gives a client: a local cluster of one single-threaded worker
process per core by default (closed, its processes with it, when the block ends), or the
scheduler at ``address``. ``map_cells`` hands the cells out longest first, one per worker
thread, and yields each result as it completes; a cell whose worker died comes back failed,
by name.
"""

from __future__ import annotations

import logging
import os
import tempfile
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from fgquad.spawn import main_module_hidden
from fgquad.sweep.cell import CellResult, failed, run_cell

log = logging.getLogger(__name__)


@contextmanager
def cluster(address: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A Dask client on a fresh local cluster, or on the scheduler at ``address`` (``tcp://host:8786``).

    Args:
        address: a running Dask scheduler; None: start a local cluster.
        workers: local worker processes (default: the cores); ignored with ``address``.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    if address is not None:
        with Client(address) as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    settings = {
        "distributed.worker.daemon": False,  # a cell may start a process of its own (the LiDAR worker)
        "distributed.scheduler.allowed-failures": 0,  # a cell that kills its worker fails; it is not retried
        "distributed.worker.memory.target": False,  # cells hold little; no spilling to disk
        "distributed.worker.memory.spill": False,
    }
    with (dask.config.set(settings), main_module_hidden(), _quiet(),
          tempfile.TemporaryDirectory(prefix="fgquad-dask-") as scratch):
        # no dashboard, and the scheduler's own HTTP endpoint on a free port rather than 8787
        scheduler = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
        local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                             silence_logs=logging.ERROR, local_directory=scratch, scheduler_kwargs=scheduler)
        try:
            with Client(local) as client:
                yield client
        finally:
            local.close()


def map_cells(client: Any, jobs: list[tuple[str, dict[str, Any], str | None, float]], estimators: list[str],
              keep_logs: bool, job: Callable[..., CellResult] = run_cell) -> Iterator[CellResult]:
    """Run every job ``(name, config dict, log or None, expected log length [s])``, longest first;
    yield each cell's result as it completes.

    No more cells are handed to the cluster than it has worker threads (counted again as each
    one completes): the scheduler gives a worker every task it is sent, and when a cell kills
    its worker, the cells queued on that worker would fail with it.

    Args:
        job: what a worker runs per cell, ``job(name, config, log, estimators, keep_logs)`` (:func:`run_cell`).
    """
    from dask.distributed import as_completed
    from distributed.scheduler import KilledWorker

    run = uuid.uuid4().hex[:8]  # keys are the scheduler's: two sweeps on one cluster must not share them
    waiting = sorted(jobs, key=lambda j: -j[3])
    running: dict[Any, str] = {}
    completed = as_completed()

    def hand_out() -> None:
        capacity = max(1, sum(client.nthreads().values()))
        while waiting and len(running) < capacity:
            name, config, log_path, _ = waiting.pop(0)
            future = client.submit(job, name, config, log_path, estimators, keep_logs, key=f"cell-{name}-{run}", pure=False)
            running[future] = name
            completed.add(future)

    try:
        hand_out()
        for future in completed:
            name = running.pop(future)
            try:
                result = future.result()
            except KilledWorker as exc:
                result = failed(name, exc)
                result.error = "KilledWorker: the worker process died running this cell (a crash, or out of memory)"
            except Exception as exc:  # noqa: BLE001 - the worker was lost, or the result could not come back
                result = failed(name, exc)
            hand_out()
            yield result
    finally:
        client.cancel(list(running))


@contextmanager
def _quiet() -> Iterator[None]:
    """The local scheduler's and nannies' INFO lines (start, stop, each cancelled key) held back: errors only."""
    loggers = [logging.getLogger(name) for name in ("distributed", "distributed.scheduler", "distributed.nanny",
                                                    "distributed.core", "distributed.http.proxy")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
