"""What ``flexarm sweep --resume`` still has to run in a sweep's folder (`runs_to_do`), and what it
refuses or repairs before.

The table ``DIR/runs.csv`` is continued only with the study it holds: a table with other columns,
or with a row that is not a run of the spec given (a changed [base], other axes, values or random
draws), is refused with what differs from ``DIR/sweep.toml``, before anything is written; a spec
that adds values or samples adds runs. A last row cut off while it was written (the sweep killed in
the middle of a write) is dropped with a one-line warning, and so are rows with a wrong number of
cells: their runs run again, as do those of rows with status interrupted, lost or error.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Sequence

from flexarm.orchestration.errors import INTERRUPTED, ConfigurationError
from flexarm.orchestration.studies.sweep.spec import SweepRun, SweepSpec, differences, load_spec
from flexarm.orchestration.studies.sweep.table import (
    ERROR,
    LOST,
    RUNS_CSV,
    SPEC_COPY,
    read_contents,
    rewrite_table,
    table_columns,
)

#: Statuses of rows that --resume runs again (an error row costs nothing to retry and may come
#: from a worker that could not read the FMUs).
RETRIED = (INTERRUPTED, LOST, ERROR)


def _what_differs(spec: SweepSpec, out_dir: Path) -> str:
    """What `spec` changes in the spec of the sweep in `out_dir` (its copy ``sweep.toml``), in words."""
    try:
        found = differences(load_spec(out_dir / SPEC_COPY), spec)
    except ConfigurationError:
        return f"{out_dir / SPEC_COPY}, the spec of that sweep, cannot be read"
    return "; ".join(found) if found else f"same spec as {out_dir / SPEC_COPY}"


def runs_to_do(spec: SweepSpec, runs: Sequence[SweepRun], out_dir: Path, resume: bool) -> List[SweepRun]:
    """The `runs` of `spec` not yet in ``out_dir/runs.csv``; with `resume`, the table is first
    checked and cut to its whole rows of finished runs (see the module docstring). Raises
    ConfigurationError, nothing changed, when the table exists without `resume` or holds another study."""
    out_dir = Path(out_dir)
    path = out_dir / RUNS_CSV
    if not path.exists():
        return list(runs)
    if not resume:
        raise ConfigurationError(f"{path} exists: pass --resume to continue that sweep, or choose another --out")
    contents = read_contents(path)
    columns = table_columns(spec)
    if contents.header and contents.header != columns:
        raise ConfigurationError(f"{path} has other columns than this sweep ({_what_differs(spec, out_dir)}); "
                                 f"use another --out")
    ids = {run.run_id for run in runs}
    foreign = [row for row in contents.rows if row["run_id"] not in ids]
    if foreign:
        raise ConfigurationError(
            f"{len(foreign)} of the {len(contents.rows)} rows of {path} are not runs of this spec "
            f"({_what_differs(spec, out_dir)}): resuming would mix two studies; resume with {out_dir / SPEC_COPY} "
            f"or a spec that only adds values, or choose another --out")
    if contents.torn is not None and not contents.header:
        print(f"flexarm: warning: {path}: its header was cut off while it was written; the table is started "
              f"again", file=sys.stderr)
    elif contents.torn is not None:
        run = f" (run {contents.torn[0]})" if contents.torn[:1] and contents.torn[0] in ids else ""
        print(f"flexarm: warning: {path}: its last row{run} was cut off while it was written (the sweep was "
              f"stopped then); the row is dropped and its run runs again", file=sys.stderr)
    if contents.misshapen:
        print(f"flexarm: warning: {path}: {len(contents.misshapen)} rows with a wrong number of cells dropped; "
              f"their runs run again", file=sys.stderr)
    kept = [row for row in contents.rows if row["status"] not in RETRIED]
    if len(kept) < len(contents.rows) or contents.torn is not None or contents.misshapen:
        rewrite_table(path, columns, kept)
    done = {row["run_id"] for row in kept}
    return [run for run in runs if run.run_id not in done]
