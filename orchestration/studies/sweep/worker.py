"""One run of a sweep, executed in a Dask worker process: `execute_run` of a `RunTask`.

A task carries plain values only: the scenario and, per FMU, the absolute path and SHA-256 of the
file the client sends (`fmu_manifest`). The worker checks that it reads the same bytes before it
runs anything, and returns what `runner.run_scenario` returns or an ``error`` outcome saying why the
run could not run: a failed run is a result, never an exception that would kill the sweep.
"""
from __future__ import annotations

import hashlib
import signal
import socket
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

from flexarm.orchestration.engines.runner import run_scenario
from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies.sweep.table import ERROR


@dataclass(frozen=True)
class RunTask:
    """What a worker gets: plain values only. fmus: (model, absolute path, sha256) per FMU."""

    run_id: str
    scenario: Scenario
    fmus: Tuple[Tuple[str, str, str], ...]
    results_dir: Optional[str] = None


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def fmu_manifest(fmus: Mapping[str, Path]) -> Tuple[Tuple[str, str, str], ...]:
    """(model, absolute path, sha256) of every FMU, as sent to the workers."""
    return tuple((model, str(Path(path).resolve()), file_digest(path)) for model, path in sorted(fmus.items()))


def manifest_digest(manifest: Sequence[Tuple[str, str, str]]) -> str:
    """Short digest of a set of FMU files (their models and contents, not their paths)."""
    return hashlib.sha256(";".join(f"{m}={d}" for m, _, d in manifest).encode()).hexdigest()[:12]


def _worker_fmus(manifest: Sequence[Tuple[str, str, str]]) -> Dict[str, Path]:
    """The FMU files as this worker sees them, checked against the client's digests."""
    fmus = {}
    for model, path, digest in manifest:
        where = f"on worker host {socket.gethostname()}"
        try:
            found = file_digest(Path(path))
        except OSError as e:
            raise ConfigurationError(f"FMU {path} cannot be read {where} ({e.strerror}); the FMU directory "
                                     f"must be on a filesystem shared by the client and every worker") from None
        if found != digest:
            raise ConfigurationError(f"FMU {path} {where} differs from the client's file (sha256 {found[:12]} "
                                     f"instead of {digest[:12]})")
        fmus[model] = Path(path)
    return fmus


#: Held while a co-simulation runs in this process: on a worker with several threads the runs
#: take turns, because pythonfmu slaves of one process share its interpreter and concurrent
#: runs have been seen to mix up their FMU log messages.
_ONE_RUN_PER_PROCESS = threading.Lock()


def execute_run(task: RunTask) -> Dict[str, Any]:
    """Run one co-simulation (in a worker process) and return its metrics, or for a run that
    could not run at all ``{"status": "error", "message": why}``: a failed run is a result."""
    try:
        fmus = _worker_fmus(task.fmus)
        with _ONE_RUN_PER_PROCESS:
            if task.results_dir is not None:
                return run_scenario(task.scenario, Path(task.results_dir), fmus=fmus)
            with tempfile.TemporaryDirectory(prefix="flexarm-run-") as scratch:
                return run_scenario(task.scenario, Path(scratch), fmus=fmus)
    except ConfigurationError as e:
        return {"status": ERROR, "message": str(e)}
    except Exception as e:  # anything else an FMU or the master raises: recorded in its row
        return {"status": ERROR, "message": f"{type(e).__name__}: {e}"}


def dask_setup(worker: Any) -> None:
    """Start of a worker process of the local cluster (`cluster.dask_client` preloads this module): it
    ignores SIGINT. Ctrl-C on a terminal goes to the whole process group; the client answers it (its rows
    kept, the runs in flight cancelled, the cluster closed), and workers interrupted too would only
    print tracebacks."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
