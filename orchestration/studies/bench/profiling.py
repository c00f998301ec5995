"""Where the stepping time of a co-simulation goes: cProfile of one run, split into each FMU's
doStep in Python, the doSteps that the FMUs' loaders serve in C (the fast path, invisible to
cProfile) with fmpy's layer around every doStep, get/set, writing results and the master loop
itself (`profile_step`). The Gauss-Seidel master's steps in C (`cosim.native_steps`) call the FMUs
without fmpy: the time of that C loop (the FMUs' steps and outputs in C, the loaders, the loop) is a
part of its own, less the doSteps it calls that run in Python."""
from __future__ import annotations

import cProfile
import pstats
import re
from pathlib import Path
from typing import Any, Dict, Optional

from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.studies.bench.timing import time_run

_FMU_PACKAGE = re.compile(r"flexarm_(?P<model>[A-Za-z0-9]+?)_\d+_\d+_\d+[/\\]")


def cumulative_time(stats, file_end: str, function: str, callers_in: Optional[str] = None) -> float:
    """Cumulative seconds of `function` in files ending with `file_end`; with `callers_in`, only
    the part called from files ending with that."""
    total = 0.0
    for (file, _, name), (_, _, _, cumulative, callers) in stats.items():
        if name != function or not file.replace("\\", "/").endswith(file_end):
            continue
        if callers_in is None:
            total += cumulative
        else:
            total += sum(c[3] for (caller_file, _, _), c in callers.items()
                         if caller_file.replace("\\", "/").endswith(callers_in))
    return total


def call_count(stats, file_end: str, function: str) -> int:
    """How many times `function` in files ending with `file_end` was called."""
    return sum(calls for (file, _, name), (_, calls, _, _, _) in stats.items()
               if name == function and file.replace("\\", "/").endswith(file_end))


def profile_step(scenario: Scenario, fmus, work_dir: Path) -> Dict[str, Any]:
    """cProfile of one co-simulation run: the stepping time split into parts (seconds, share of the
    stepping time); set-up and freeing of the instances apart."""
    instance_of = {u.description.coSimulation.modelIdentifier: u.name
                   for u in plan_system(scenario.system(fmus)).units}
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        run = time_run(scenario, fmus, work_dir)
    finally:
        profiler.disable()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]  # not in typeshed
    fmu_steps: Dict[str, float] = {}
    through_fmpy = 0.0     # the part of fmu_steps called through fmpy's functions (not the C loop)
    for (file, _, name), (_, _, _, cumulative, callers) in stats.items():
        found = _FMU_PACKAGE.search(file)
        if name == "do_step" and found and Path(file).as_posix().endswith("base/slave.py"):
            instance = instance_of.get(found["model"], found["model"])
            fmu_steps[instance] = fmu_steps.get(instance, 0.0) + cumulative
            through_fmpy += sum(c[3] for (caller_file, _, _), c in callers.items()
                                if "fmpy" in Path(caller_file).parts)
    loop_file = "orchestration/cosim/master.py"
    do_step = cumulative_time(stats, "fmpy/fmi2.py", "fmi2DoStep", loop_file)
    get_set = (cumulative_time(stats, "fmpy/fmi2.py", "fmi2GetReal", loop_file)
               + cumulative_time(stats, "fmpy/fmi2.py", "fmi2SetReal", loop_file))
    results = cumulative_time(stats, "orchestration/engines/runner.py", "row")
    native_loop = cumulative_time(stats, "orchestration/cosim/native_steps.py", "run")
    loop = cumulative_time(stats, loop_file, "_run")
    total = cumulative_time(stats, loop_file, "simulate")
    parts = {f"{instance} doStep in Python": fmu_steps.get(instance, 0.0) for instance in sorted(instance_of.values())}
    parts["doStep in the loaders' fast path (C) and fmpy's layer"] = do_step - through_fmpy
    parts["get/set, output getters included"] = get_set
    parts["results (CSV, metrics)"] = results
    in_python_from_c = sum(fmu_steps.values()) - through_fmpy
    parts["Gauss-Seidel steps in C (FMUs' C, loaders, loop)"] = native_loop - in_python_from_c
    parts["master loop itself"] = loop - do_step - get_set - results - native_loop
    return {"scenario": scenario.name, "simulated_s": run["t_end"], "status": run["status"],
            "stepping_s": loop, "setup_s": total - loop, "parts_s": parts,
            "parts_share": {k: v / loop for k, v in parts.items()} if loop > 0 else {}}
