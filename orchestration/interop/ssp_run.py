"""Running the system of an SSP package with this project's co-simulation master: ``flexarm run --ssp``."""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

from flexarm.orchestration.cosim.system import VariableRef
from flexarm.orchestration.engines.metrics import LIMIT_NAME
from flexarm.orchestration.engines.runner import alpha_as_run, run_recorded, simulate_system
from flexarm.orchestration.engines.scenarios import (
    DEFAULT_MASTER,
    DEFAULT_STEP,
    DEFAULT_STOP_TIME,
    default_output_interval,
)
from flexarm.orchestration.interop.ssp import read_ssp_system


def run_ssp(ssp: Path, out_dir: Path, *, stop_time: Optional[float] = None, step: Optional[float] = None,
            master_name: Optional[str] = None, output_interval: Optional[float] = None,
            step_tolerance: Optional[float] = None, overrides: Sequence[Tuple[str, str]] = (),
            record: Sequence[str] = (), quiet: bool = True) -> Dict[str, object]:
    """Run the system of the SSP package `ssp` (`ssp.read_ssp_system`) with the
    co-simulation master, writing the files of `run_scenario`.

    A setting not given is the package's (stop time of its DefaultExperiment, step, master and
    output interval of its scenario annotation), else the default of a scenario. overrides:
    (``instance.variable``, value text) pairs replacing or adding start values; record: extra
    variables to record. The FMUs are extracted into a temporary directory removed after the run.
    Returns the metrics written to ``out_dir/metrics.json`` (as `run_scenario`).
    """
    ssp = Path(ssp)
    with tempfile.TemporaryDirectory(prefix="flexarm_ssp_") as unzip_dir:
        system = read_ssp_system(ssp, Path(unzip_dir))
        spec = system.spec
        for name, value in overrides:
            spec.values[VariableRef.parse(name)] = value
        spec.record += [VariableRef.parse(name) for name in record]
        spec.inquire.append(VariableRef.parse(LIMIT_NAME))
        stop_time = first_given(stop_time, system.stop_time, DEFAULT_STOP_TIME)
        step = first_given(step, system.step, DEFAULT_STEP)
        master_name = first_given(master_name, system.master, DEFAULT_MASTER)
        output_interval = first_given(output_interval, system.output_interval, default_output_interval(step))
        stored = system.scenario
        settings = {"ssp": ssp.name, "case": int(stored["case"]) if "case" in stored else None,
                    "controller": stored.get("controller"), "alpha": alpha_as_run(spec.values), "engine": "cosim",
                    "master": master_name, "stop_time": stop_time, "step": step,
                    "output_interval": output_interval or step}
        return run_recorded(out_dir, ssp.stem, spec.start_time, stop_time, quiet, settings, spec.values,
                             lambda sink, progress, stop: simulate_system(
                                 spec, master_name=master_name, stop_time=stop_time, step=step,
                                 output_interval=output_interval, step_tolerance=step_tolerance,
                                 sink=sink, progress=progress, stop=stop))


def first_given(*choices):
    return next(choice for choice in choices if choice is not None)
