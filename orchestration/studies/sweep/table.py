"""The sweep's output directory and its table ``runs.csv``: columns, rows, writing and reading.

Columns and statuses are described in the docstring of the `flexarm.orchestration.studies.sweep`
package (Runs and results). Rows are appended one by one, each by one write (`RunTable`), so an
interrupted sweep keeps the rows it has; `read_contents` tells a last row cut off by a kill,
which `resume` drops.
"""
from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from flexarm.orchestration.engines.metrics import LoopMetrics
from flexarm.orchestration.engines.runner import write_text
from flexarm.orchestration.engines.scenarios import LINKS
from flexarm.orchestration.errors import ResultsWriteError
from flexarm.orchestration.studies.sweep.spec import RUN_OPTIONS, SweepRun, SweepSpec, variable_column

RUNS_CSV = "runs.csv"
SPEC_COPY = "sweep.toml"
RUNS_DIR = "runs"
ERROR, LOST = "error", "lost"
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


@dataclass
class TableContents:
    """What a runs table holds: its header, its whole rows, the cells of a last row cut off while
    it was written (None when the table ends with a whole row) and rows with a wrong number of cells."""

    header: List[str]
    rows: List[Dict[str, str]]
    torn: Optional[List[str]]
    misshapen: List[List[str]]


def read_contents(path: Path) -> TableContents:
    """The rows of the table at `path`, a last row cut off by a kill in the middle of its write told apart.

    A whole row ends with its line end outside quotes: a table that ends otherwise (no line end, or
    an odd number of quote characters, which the csv module always writes in pairs) ends in a torn
    row. A table whose header itself was cut off has no header and no rows."""
    text = Path(path).read_bytes().decode("utf-8", errors="replace")
    records = list(csv.reader(io.StringIO(text, newline="")))
    torn = records.pop() if text and (not text.endswith("\n") or text.count('"') % 2) else None
    header = records[0] if records else []
    body = records[1:]
    return TableContents(header, [dict(zip(header, cells)) for cells in body if len(cells) == len(header)], torn,
                         [cells for cells in body if len(cells) != len(header)])


def read_table(path: Path) -> Tuple[List[str], List[Dict[str, str]]]:
    """Header and whole rows of a runs table (`read_contents`)."""
    contents = read_contents(path)
    return contents.header, contents.rows


def csv_line(columns: Sequence[str], row: Mapping[str, str]) -> str:
    """One row of the table as written, with its line end (cells of `row` not in `columns` left out)."""
    line = io.StringIO()
    csv.DictWriter(line, columns, extrasaction="ignore").writerow(row)
    return line.getvalue()


def _header_line(columns: Sequence[str]) -> str:
    return csv_line(columns, dict(zip(columns, columns)))


class RunTable:
    """``runs.csv`` opened to append rows, each written whole by one `os.write`, so that a sweep stopped
    at any point leaves whole rows (only a kill in the middle of a write can cut off the last one,
    which `resume` repairs). A write that fails (no space left) is cut back to the rows before it and
    raises `ResultsWriteError` naming the file."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as error:
            raise ResultsWriteError(self.path, error) from None
        if os.fstat(self._fd).st_size == 0:
            self._write(_header_line(self.columns))

    def append(self, row: Mapping[str, str]) -> None:
        self._write(csv_line(self.columns, row))

    def _write(self, line: str) -> None:
        data = line.encode("utf-8")
        size = os.fstat(self._fd).st_size
        written = 0
        try:
            while written < len(data):
                written += os.write(self._fd, data[written:])
        except OSError as error:
            os.ftruncate(self._fd, size)
            raise ResultsWriteError(self.path, error, "the rows before are kept whole; continue with --resume "
                                                      "once there is space") from None

    def close(self) -> None:
        os.close(self._fd)


def rewrite_table(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, str]]) -> None:
    """Replace the table by `rows`, atomically (`write_text`)."""
    write_text(path, _header_line(columns) + "".join(csv_line(columns, row) for row in rows))
