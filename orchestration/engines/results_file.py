"""Read a ``results.csv`` written by `recorder.CsvRecorder` into numpy arrays, one per column."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Iterator

import numpy as np

from flexarm.orchestration.engines.metrics import TAIL_FRACTION


class Results:
    """The columns of a results file: ``results["plant.y_tip[1]"]`` is an array over ``results.time``."""

    def __init__(self, columns: Dict[str, np.ndarray]):
        self._columns = columns
        self.time = columns["time"]

    def __getitem__(self, column: str) -> np.ndarray:
        return self._columns[column]

    def __contains__(self, column: str) -> bool:
        return column in self._columns

    def __iter__(self) -> Iterator[str]:
        return iter(self._columns)

    def tail(self) -> np.ndarray:
        """Mask of the last quarter of the time reached, the window of the tail metrics (`metrics`)."""
        t = self.time
        return t >= t[0] + TAIL_FRACTION * (t[-1] - t[0]) if t.size else np.zeros(0, bool)


def read_results(path: Path) -> Results:
    """All columns of the results file at `path` (arrays of length 0 when it has no rows)."""
    with open(path) as f:
        header = [c.strip('"') for c in f.readline().rstrip("\n").split(",")]
        rows = [line.split(",") for line in f if line.strip()]
    data = np.array(rows, dtype=float).reshape(len(rows), -1 if rows else len(header))
    if data.shape[1] != len(header):
        raise ValueError(f"{path}: {data.shape[1]} values per row but {len(header)} columns")
    return Results({name: data[:, k] for k, name in enumerate(header)})
