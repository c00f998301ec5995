"""Streaming CSV results: column naming and atomic writing.

Format (readable by ``fmpy.util.read_csv``):

* first line: the quoted column names separated by commas, first ``"time"``, then one column per
  recorded signal named ``instance.variable`` (``"plant.tip_x"``, ``"controller.tau[1]"``);
* FMI structured names with two indices are spelled with a semicolon instead of the comma,
  ``plant.delta[1,2]`` becomes ``"plant.delta[1;2]"``, because the reader splits the header at
  every comma, quoted or not;
* one line per recorded communication point, each value written with ``repr`` (the shortest
  decimal string that reads back as the same double), so rerunning a run gives the same bytes.

Rows go to a hidden temporary file in the output directory as they are produced; `close`
renames it to its final name, also when the run stopped early (fault, divergence, Ctrl-C), so
what was computed is kept and a reader never sees a half-written file under the final name.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

#: Buffer size of the CSV file: rows are small, so a large buffer keeps write calls rare.
_BUFFER_BYTES = 1 << 20


def column_name(instance: str, variable: str) -> str:
    """CSV column of a variable: ``instance.variable`` with commas spelled as semicolons."""
    return f"{instance}.{variable.replace(',', ';')}"


def variable_name(column: str) -> str:
    """Inverse of `column_name` for the variable part: ``delta[1;2]`` -> ``delta[1,2]``."""
    return column.replace(";", ",")


class CsvRecorder:
    """Writes rows ``time, v1, v2, ...`` to ``path`` through a temporary file renamed on `close`."""

    def __init__(self, path: Path, columns: Sequence[str]):
        if any('"' in c or "," in c for c in columns):
            raise ValueError(f"column names must not contain quotes or commas: {list(columns)}")
        self.path = Path(path)
        self.columns = ["time", *columns]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        self._tmp = Path(tmp)
        os.chmod(self._tmp, 0o644)  # mkstemp creates it private; results are ordinary files
        self._file = os.fdopen(fd, "w", buffering=_BUFFER_BYTES, newline="\n")
        self._file.write(",".join(f'"{c}"' for c in self.columns) + "\n")
        self.rows = 0

    def write(self, time: float, values: Iterable[float]) -> None:
        """Append one row (the hot path: one string join and one buffered write)."""
        self._file.write(f"{time!r},{','.join(map(repr, values))}\n")
        self.rows += 1

    def close(self) -> None:
        """Flush and move the file to its final name (idempotent)."""
        if self._file.closed:
            return
        self._file.close()
        os.replace(self._tmp, self.path)

    def __enter__(self) -> "CsvRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
