"""A sweep's runs on a Dask cluster: the client (`dask_client`), the runs submitted and their rows
written as they finish (`execute`), the whole sweep (`run_sweep`) and its throughput (`sweep_throughput`).

How the cluster and the FMU files are used is in the docstring of the
`flexarm.orchestration.studies.sweep` package (Workers and FMU files). Dask is imported inside the
functions, so that reading a spec or a table does not need it.
"""
from __future__ import annotations

import logging
import os
import sys
import tempfile
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional, Sequence, Tuple

from flexarm.orchestration.cosim.progress import ProgressBar
from flexarm.orchestration.engines.runner import find_fmus, write_text
from flexarm.orchestration.errors import COMPLETED, DIVERGED, ConfigurationError
from flexarm.orchestration.studies.output_lock import output_lock
from flexarm.orchestration.studies.sweep.progress import NoSweepProgress, SweepProgress
from flexarm.orchestration.studies.sweep.resume import runs_to_do
from flexarm.orchestration.studies.sweep.spec import SweepRun, SweepSpec, expand, parse_spec
from flexarm.orchestration.studies.sweep.table import (
    LOST,
    RUNS_CSV,
    RUNS_DIR,
    SPEC_COPY,
    RunTable,
    table_columns,
    table_row,
)
from flexarm.orchestration.studies.sweep.worker import RunTask, execute_run, fmu_manifest, manifest_digest

#: How long the scheduler of a local cluster waits for a worker when it has none left before it gives
#: up the runs not yet done (rows ``lost``): a worker killed while its nanny still waits for it to start
#: is not restarted. Longer than a worker process takes to start on a loaded machine.
NO_WORKERS_TIMEOUT = "2 minutes"


def _failed(status: str) -> bool:
    """A run without a result: neither completed nor diverged (divergence is a result)."""
    return status not in (COMPLETED, DIVERGED)


def machine_workers() -> int:
    """CPUs this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@contextmanager
def dask_client(scheduler: Optional[str] = None, workers: Optional[int] = None) -> Iterator[Any]:
    """A dask.distributed Client: of the scheduler at `scheduler`, or of a LocalCluster of
    `workers` processes (default `machine_workers`) with one thread each, closed on exit."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        if workers is not None:
            raise ConfigurationError("--workers sizes a local cluster; a --scheduler's cluster has its own workers")
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise ConfigurationError(f"cannot connect to the Dask scheduler at {scheduler}: {e}") from None
        threads = client.nthreads()
        if any(n > 1 for n in threads.values()):
            print(f"flexarm: warning: some workers of {scheduler} have several threads, but a process runs one "
                  "co-simulation at a time; start workers with --nthreads 1", file=sys.stderr)
        with client:
            yield client
        return
    workers = machine_workers() if workers is None else workers
    if workers < 1:
        raise ConfigurationError(f"--workers must be at least 1, not {workers}")
    with dask.config.set({"distributed.scheduler.no-workers-timeout": NO_WORKERS_TIMEOUT}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR, preload=[execute_run.__module__])
    with cluster, Client(cluster) as client:
        yield client


@dataclass
class SweepReport:
    table: Path
    total: int       # runs of the spec
    skipped: int     # already in the table
    executed: int    # run now (a row each)
    failed: int      # of those, rows whose status is neither completed nor diverged
    wall_time_s: float


def execute(runs: Sequence[SweepRun], spec: SweepSpec, out_dir: Path, client: Any,
            fmus: Mapping[str, Path], progress=None) -> Tuple[int, int]:
    """Run `runs` on the cluster of `client`, appending a row to ``out_dir/runs.csv`` as each
    finishes; returns (rows written, failed). On KeyboardInterrupt the runs still in flight are
    cancelled (and have no row)."""
    from dask.distributed import as_completed

    out_dir = Path(out_dir)
    manifest = fmu_manifest(fmus)
    digest = manifest_digest(manifest)
    progress = NoSweepProgress() if progress is None else progress
    table = RunTable(out_dir / RUNS_CSV, table_columns(spec))
    token = uuid.uuid4().hex[:8]
    futures = {}
    for run in runs:
        results_dir = str((out_dir / RUNS_DIR / run.run_id).resolve()) if spec.keep_results else None
        future = client.submit(execute_run, RunTask(run.run_id, run.scenario, manifest, results_dir),
                               key=f"flexarm-run-{run.run_id}-{token}")
        futures[future.key] = (future, run)
    written = failed = 0
    progress.draw()
    try:
        for future in as_completed([f for f, _ in futures.values()]):
            run = futures[future.key][1]
            try:
                outcome = future.result()
            except Exception as e:  # the worker died (KilledWorker) or the task was lost
                outcome = {"status": LOST, "message": f"{type(e).__name__}: {e}"}
            future.release()
            table.append(table_row(run, outcome, digest))
            written += 1
            failed += _failed(outcome["status"])
            progress.update(_failed(outcome["status"]))
    finally:
        client.cancel([f for f, _ in futures.values() if not f.done()])
        table.close()
        progress.close()
    return written, failed


def run_sweep(spec: SweepSpec, out_dir: Path, *, fmus: Mapping[str, Path], client: Any = None,
              scheduler: Optional[str] = None, workers: Optional[int] = None, resume: bool = False,
              quiet: bool = True) -> SweepReport:
    """Run the sweep `spec` (`load_spec`) into `out_dir`: one row per run in ``runs.csv``.

    fmus: model name -> FMU file (`find_fmus`), read by every worker. client: a Dask client to use;
    otherwise a cluster is opened with `dask_client(scheduler, workers)` (a local one sized to the
    runs left when `scheduler` is None). resume: skip the runs already in ``out_dir/runs.csv``
    (`resume.runs_to_do`). quiet: no progress. Returns a `SweepReport` (counts of runs, wall time,
    the table's path). Holds `output_lock` on `out_dir` throughout: raises ConfigurationError,
    nothing written, when another command is writing into it; ResultsWriteError (naming the file)
    when a file cannot be written (the table keeps its whole rows).
    """
    out_dir = Path(out_dir)
    wall0 = time.perf_counter()
    with output_lock(out_dir, "flexarm sweep"):
        runs = expand(spec)
        todo = runs_to_do(spec, runs, out_dir, resume)
        write_text(out_dir / SPEC_COPY, spec.source)
        written = failed = 0
        if todo:
            progress = NoSweepProgress() if quiet else SweepProgress(len(todo),
                                                                     terminal=ProgressBar.wanted(quiet=False))
            if client is not None:
                written, failed = execute(todo, spec, out_dir, client, fmus, progress)
            else:
                if scheduler is None:
                    workers = min(machine_workers() if workers is None else workers, len(todo))
                with dask_client(scheduler, workers) as own:
                    written, failed = execute(todo, spec, out_dir, own, fmus, progress)
    return SweepReport(out_dir / RUNS_CSV, len(runs), len(runs) - len(todo), written, failed,
                       time.perf_counter() - wall0)


def _ready() -> bool:
    """Run on every worker before timing: unpickling it imports this module, thus the project."""
    return True


def sweep_throughput(n_workers: int, *, runs: Optional[int] = None, stop_time: float = 0.02,
                     fmus: Optional[Mapping[str, Path]] = None) -> float:
    """Runs per minute of a sweep on a local cluster of `n_workers` processes.

    The sweep is `runs` (default 4 per worker) copies of case 2 with the proposed controller
    over `stop_time` seconds, told apart by the controller's weight seed (its initial weights
    are zero, so every run does the same work). Timed from the first submission to the last
    row, after the cluster has started and imported the project in every worker.
    """
    runs = 4 * n_workers if runs is None else runs
    fmus = find_fmus(None) if fmus is None else fmus
    spec = parse_spec(f'[base]\ncase = 2\ncontroller = "proposed"\nstop_time = {stop_time!r}\n'
                      f'[grid]\n"controller.seed" = {list(range(runs))}\n', "throughput sweep")
    with tempfile.TemporaryDirectory(prefix="flexarm-sweep-") as scratch, \
            dask_client(workers=n_workers) as client:
        client.run(_ready)
        wall0 = time.perf_counter()
        execute(expand(spec), spec, Path(scratch), client, fmus)
        return 60.0 * runs / (time.perf_counter() - wall0)
