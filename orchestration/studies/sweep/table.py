"""The sweep's output directory and its table ``runs.csv``: columns, rows, reading, and what
``--resume`` still has to run (`runs_to_do`).

Columns and statuses are described in the docstring of the `flexarm.orchestration.studies.sweep`
package (Runs and results). Rows are appended and flushed one by one (`RunTable`), so an
interrupted sweep keeps the rows it has.
"""
from __future__ import annotations

import csv
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Dict, List, Mapping, Sequence, Tuple

from flexarm.orchestration.engines.metrics import LoopMetrics
from flexarm.orchestration.engines.scenarios import LINKS
from flexarm.orchestration.errors import INTERRUPTED, ConfigurationError
from flexarm.orchestration.studies.sweep.spec import RUN_OPTIONS, SweepRun, SweepSpec, variable_column

RUNS_CSV = "runs.csv"
SPEC_COPY = "sweep.toml"
RUNS_DIR = "runs"
ERROR, LOST = "error", "lost"
#: Statuses of rows that --resume runs again (an error row costs nothing to retry and may come
#: from a worker that could not read the FMUs).
RETRIED = (INTERRUPTED, LOST, ERROR)
#: Run settings in the table, from the run's metrics or, for a run that did not start, its scenario.
SETTINGS = ("case", "controller", "alpha", "engine", "master", "stop_time", "step", "output_interval")
#: Scalar results of `run_scenario` in the table, after the swept FMU variables.
OUTCOME = ("t_end", "macro_steps", "wall_time_s", "deflection_ratio_limit")
#: Metrics of `metrics.LoopMetrics` with one value per link (the others have one value per run).
PER_LINK_METRICS = ("rms_output_error", "rms_tip_error", "tail_max_output_error", "tail_max_tip_error",
                    "peak_torque", "peak_mode")


def metric_columns() -> List[str]:
    """Table columns of the metrics of `metrics.LoopMetrics`: each per-link metric as ``name[i]``."""
    return [f"{name}[{i}]" if name in PER_LINK_METRICS else name
            for name in LoopMetrics([], {}).result()
            for i in (range(1, LINKS + 1) if name in PER_LINK_METRICS else (0,))]


def table_columns(spec: SweepSpec) -> List[str]:
    return ["run_id", "status", "message", *SETTINGS, *spec.variable_columns, *OUTCOME,
            *metric_columns(), "warnings", "fmus"]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def table_row(run: SweepRun, outcome: Mapping[str, Any], fmus_digest: str) -> Dict[str, str]:
    """The table row of a run from what `execute_run` returned."""
    row: Dict[str, Any] = {"run_id": run.run_id, "status": outcome["status"], "message": outcome.get("message"),
                           "fmus": fmus_digest}
    for name in SETTINGS:
        row[name] = outcome[name] if name in outcome else getattr(run.scenario, name)
    for name, value in run.point.items():
        if name not in RUN_OPTIONS:
            row[variable_column(name)] = value
    for name, value in outcome.items():
        if isinstance(value, list) and name != "warnings":
            row.update({f"{name}[{i}]": v for i, v in enumerate(value, start=1)})
        elif name not in SETTINGS and not isinstance(value, (dict, list)):
            row[name] = value
    row["warnings"] = " | ".join(outcome.get("warnings", []))
    return {name: _cell(value) for name, value in row.items()}


def read_table(path: Path) -> Tuple[List[str], List[Dict[str, str]]]:
    """Header and rows of a runs table."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


class RunTable:
    """``runs.csv``: rows appended and flushed one by one, so an interrupted sweep keeps them."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        new = not self.path.exists()
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, self.columns, extrasaction="ignore")
        if new:
            self._writer.writeheader()
            self._file.flush()

    def append(self, row: Mapping[str, str]) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _rewrite(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, str]]) -> None:
    """Replace the table by `rows` through a temporary file renamed into place."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    with os.fdopen(fd, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def runs_to_do(spec: SweepSpec, runs: Sequence[SweepRun], out_dir: Path, resume: bool) -> List[SweepRun]:
    """The `runs` of `spec` not yet in ``out_dir/runs.csv`` (rows to retry are dropped from it)."""
    path = Path(out_dir) / RUNS_CSV
    if not path.exists():
        return list(runs)
    if not resume:
        raise ConfigurationError(f"{path} exists: pass --resume to continue that sweep, or choose another --out")
    header, rows = read_table(path)
    columns = table_columns(spec)
    if header != columns:
        raise ConfigurationError(f"{path} has other columns than this sweep (swept FMU variables "
                                 f"{', '.join(spec.variable_columns) or 'none'}); use another --out")
    # a row cut short (the sweep killed while writing it) has missing cells: it is run again
    kept = [row for row in rows if row["status"] not in RETRIED and None not in row and None not in row.values()]
    if len(kept) < len(rows):
        _rewrite(path, columns, kept)
    done = {row["run_id"] for row in kept}
    return [run for run in runs if run.run_id not in done]
