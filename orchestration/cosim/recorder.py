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
A write that fails (no space left on the device) cuts the file back to its last whole row before
it is renamed, and raises `ResultsWriteError` naming the file and the time up to which rows are kept.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable, List, Optional, Sequence

from ..errors import ResultsWriteError

#: Rows are collected up to this many characters (ASCII: bytes) before one write call.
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
        self.rows = 0
        self._pending: List[str] = [",".join(f'"{c}"' for c in self.columns) + "\n"]
        self._pending_chars = 0
        # What is on disk, whole: rows, bytes (header included) and the time of the last row.
        self._kept_rows, self._kept_bytes = 0, 0
        self._kept_time: Optional[float] = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        except OSError as error:
            raise ResultsWriteError(self.path, error) from None
        self._tmp = Path(tmp)
        os.chmod(self._tmp, 0o644)  # mkstemp creates it private; results are ordinary files
        self._closed = False

    def write(self, time: float, values: Iterable[float]) -> None:
        """Append one row (the hot path: one string join, written in chunks of `_BUFFER_BYTES`)."""
        line = f"{time!r},{','.join(map(repr, values))}\n"
        self._pending.append(line)
        self._pending_chars += len(line)
        self.rows += 1
        if self._pending_chars >= _BUFFER_BYTES:
            self._flush()

    def _flush(self) -> None:
        chunk = "".join(self._pending).encode("ascii")
        self._pending.clear()
        self._pending_chars = 0
        written = 0
        try:
            while written < len(chunk):
                written += os.write(self._fd, chunk[written:])
        except OSError as error:
            self._keep_whole_rows(chunk[:written])
            kept = (f"the {self._kept_rows} rows up to t = {self._kept_time!r} s are kept"
                    if self._kept_time is not None else "only its header is kept")
            self.close()
            raise ResultsWriteError(self.path, error, kept) from None
        self._keep_whole_rows(chunk)

    def _keep_whole_rows(self, written: bytes) -> None:
        """Account for the bytes of a chunk now on disk; after a failed write, cut the file back to
        the last whole line among them."""
        whole = written[: written.rfind(b"\n") + 1]
        lines = whole.splitlines()
        if self._kept_bytes == 0 and lines:
            lines = lines[1:]                                 # the header
        if lines:
            self._kept_time = float(lines[-1].split(b",", 1)[0])
        self._kept_rows += len(lines)
        self._kept_bytes += len(whole)
        if len(whole) != len(written):
            os.ftruncate(self._fd, self._kept_bytes)

    @property
    def kept_time(self) -> Optional[float]:
        """Time of the last row that is on disk whole (after a failed write, where the results end)."""
        return self._kept_time

    def close(self) -> None:
        """Write what is pending and move the file to its final name (idempotent)."""
        if self._closed:
            return
        try:
            if self._pending:
                self._flush()
        finally:
            if not self._closed:
                self._closed = True
                os.close(self._fd)
                os.replace(self._tmp, self.path)

    def __enter__(self) -> "CsvRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
