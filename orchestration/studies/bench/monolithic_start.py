"""The monolithic engine over the start of the reference run (the chattering and the start of the
sliding, the costliest part of a run), timed and split under cProfile."""
from __future__ import annotations

import cProfile
import pstats
from pathlib import Path
from typing import Any, Dict, List, Optional

from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies.bench.profiling import cumulative_time
from flexarm.orchestration.studies.bench.timing import median_of, time_run


def monolithic_start(scenario: Scenario, repeats: int, fmus, work_dir: Path,
                     missing: List[str]) -> Optional[Dict[str, Any]]:
    """The monolithic run `scenario`: the timed run (median of `repeats`) and a cProfile split of one
    more; None (with a note in `missing`) without the engine."""
    try:
        run = median_of(repeats, lambda: time_run(scenario, fmus, work_dir), "stepping_s")
    except ConfigurationError as error:
        missing.append(f"monolithic: {error}")
        return None
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        time_run(scenario, fmus, work_dir)
    finally:
        profiler.disable()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]  # not in typeshed
    engine = "orchestration/engines/monolithic.py"
    stepping = cumulative_time(stats, engine, "execute")
    parts = {"compiled integration (C, between events)": cumulative_time(
                 stats, "orchestration/engines/native_loop.py", "advance"),
             "decisions at events (Python)": cumulative_time(stats, engine, "_switch"),
             "rows (CSV, metrics)": cumulative_time(stats, "orchestration/engines/runner.py", "row")}
    parts["the rest (the loop in Python; the solver, without the C loop)"] = stepping - sum(parts.values())
    return {**run, "profile": {"stepping_s": stepping, "parts_s": parts,
                               "parts_share": {k: v / stepping for k, v in parts.items()} if stepping > 0 else {}}}
