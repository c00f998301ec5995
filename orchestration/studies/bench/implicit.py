"""The implicit master's cost per communication step against the Gauss-Seidel master's, and its work."""
from __future__ import annotations

import cProfile
import pstats
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict

from flexarm.orchestration.cosim.implicit_master import IMPLICIT
from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.studies.bench.profiling import call_count, cumulative_time
from flexarm.orchestration.studies.bench.timing import median_of, time_run

GAUSS_SEIDEL = "gauss-seidel"


def implicit_cost(scenario: Scenario, fmus, repeats: int, work_dir: Path) -> Dict[str, Any]:
    """Microseconds per communication step of the implicit and the Gauss-Seidel master on `scenario`,
    their ratio, the implicit master's work per step and the share of its stepping time (under
    cProfile) the FMUs spend in their Python code getting and setting their states, and how many of
    those Python calls a step makes (the FMUs' loaders serve the others in C)."""
    def timed(master: str) -> Dict[str, Any]:
        return median_of(repeats, lambda: time_run(replace(scenario, master=master), fmus, work_dir), "stepping_s")

    runs = {m: timed(m) for m in (GAUSS_SEIDEL, IMPLICIT)}
    implicit, gauss_seidel = runs[IMPLICIT], runs[GAUSS_SEIDEL]
    stats = implicit["iteration"]
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        profiled = time_run(replace(scenario, master=IMPLICIT), fmus, work_dir)
    finally:
        profiler.disable()
    stats_of_profile = pstats.Stats(profiler).stats  # type: ignore[attr-defined]  # not in typeshed
    # the FMUs' own code serving fmi2GetFMUstate / fmi2SetFMUstate, whether the master's steps call them
    # from Python (fmpy) or from C (cosim.implicit_native)
    state_functions = ("_get_fmu_state", "_set_fmu_state")
    state_s = sum(cumulative_time(stats_of_profile, "base/slave.py", f) for f in state_functions)
    state_calls = sum(call_count(stats_of_profile, "base/slave.py", f) for f in state_functions)
    return {"scenario": scenario.name, "steps": implicit["macro_steps"],
            "status": {m: r["status"] for m, r in runs.items()},
            "gauss_seidel_us_per_step": gauss_seidel["us_per_step"], "implicit_us_per_step": implicit["us_per_step"],
            "implicit_over_gauss_seidel": implicit["us_per_step"] / gauss_seidel["us_per_step"],
            **{key: stats[key] for key in ("holder_steps_per_step", "follower_steps_per_step", "evaluations_per_step")},
            "state_share": state_s / profiled["stepping_s"] if profiled["stepping_s"] > 0 else None,
            "python_state_calls_per_step": state_calls / profiled["macro_steps"] if profiled["macro_steps"] else None}
