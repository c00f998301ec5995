"""Run one scenario with an engine and write ``results.csv`` and ``metrics.json``.

`run_scenario` is the library entry point used by the CLI and by anything running several
scenarios (it takes and returns plain values, so it can run in a process pool; give such callers
the FMU files explicitly so workers do not build them concurrently).

Engines. An engine is a function ``engine(scenario, fmus, sink, progress, stop) -> Outcome``
(`master.Outcome`): it calls ``sink.begin(columns, constants)`` once, then ``sink.row(time,
values)`` per output point, with the column names the co-simulation uses (`recorder`), and
raises `ConfigurationError` for anything wrong before the first step. ``cosim`` runs the FMUs
with `master.simulate`; ``monolithic`` is `orchestration.monolithic.simulate` with the same
signature, used when that module is installed.
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, Mapping, Optional, Sequence

from . import master
from .master import Outcome, StopRequest
from .metrics import LIMIT_NAME, LoopMetrics
from .progress import progress_for
from .recorder import CsvRecorder
from .scenarios import PLANT, Scenario
from .step_control import StepControl
from .system import ConfigurationError, plan_system

RESULTS_CSV = "results.csv"
METRICS_JSON = "metrics.json"
DEFAULT_FMU_DIR = Path("build") / "fmus"


class ResultSink:
    """Streams rows to the CSV and to the metrics accumulator (`master.RowSink`)."""

    def __init__(self, out_dir: Path):
        self.out_dir = Path(out_dir)
        self.recorder: Optional[CsvRecorder] = None
        self.metrics: Optional[LoopMetrics] = None

    def begin(self, columns: Sequence[str], constants: Dict[str, float]) -> None:
        self.recorder = CsvRecorder(self.out_dir / RESULTS_CSV, columns)
        self.metrics = LoopMetrics(columns, constants)

    def row(self, time: float, values: Sequence[float]) -> None:
        self.recorder.write(time, values)
        self.metrics.add(time, values)

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()


def cosim_engine(scenario: Scenario, fmus: Mapping[str, Path], sink, progress, stop: StopRequest) -> Outcome:
    plan = plan_system(scenario.system(fmus))
    loop = None if scenario.step_tolerance is None else StepControl(rtol=scenario.step_tolerance, compare=(PLANT,))
    return master.simulate(plan, master=scenario.master, stop_time=scenario.stop_time, step=scenario.step,
                           output_interval=scenario.effective_output_interval(), sink=sink,
                           progress=progress, stop=stop, loop=loop)


def monolithic_engine(scenario: Scenario, fmus: Mapping[str, Path], sink, progress, stop: StopRequest) -> Outcome:
    if importlib.util.find_spec(f"{__package__}.monolithic") is None:
        raise ConfigurationError("the monolithic engine is not part of this installation")
    module = importlib.import_module(f"{__package__}.monolithic")
    return module.simulate(scenario, fmus, sink, progress, stop)


ENGINES: Dict[str, Callable[..., Outcome]] = {"cosim": cosim_engine, "monolithic": monolithic_engine}


def find_fmus(fmu_dir: Optional[Path]) -> Dict[str, Path]:
    """FMU files by model name: ``*.fmu`` in `fmu_dir`, or the project's FMUs built on demand."""
    if fmu_dir is None:
        from .build import ensure_fmus
        return {name: Path(path) for name, path in ensure_fmus(DEFAULT_FMU_DIR).items()}
    fmu_dir = Path(fmu_dir)
    if not fmu_dir.is_dir():
        raise ConfigurationError(f"FMU directory not found: {fmu_dir}")
    return {p.stem: p for p in sorted(fmu_dir.glob("*.fmu"))}


def run_scenario(scenario: Scenario, out_dir: Path, *, fmus: Optional[Mapping[str, Path]] = None,
                 quiet: bool = True) -> Dict[str, object]:
    """Run `scenario`, write ``out_dir/results.csv`` and ``out_dir/metrics.json``, return the metrics.

    fmus: model name -> FMU file (default: `find_fmus(None)`). quiet: no progress bar.
    Raises ConfigurationError (nothing written) when the run cannot start; otherwise the status
    in the returned metrics says how it ended (completed, diverged, failed, interrupted).
    """
    if scenario.engine not in ENGINES:
        raise ConfigurationError(f"unknown engine '{scenario.engine}' (choose from {', '.join(ENGINES)})")
    fmus = find_fmus(None) if fmus is None else fmus
    out_dir = Path(out_dir)
    sink = ResultSink(out_dir)
    progress = progress_for(0.0, scenario.stop_time, scenario.name, quiet)
    stop = StopRequest()
    wall0 = time.perf_counter()
    try:
        with stop.on_sigint():
            outcome = ENGINES[scenario.engine](scenario, fmus, sink, progress, stop)
    finally:
        sink.close()
        progress.close()
    metrics = {
        "case": scenario.case,
        "controller": scenario.controller,
        "alpha": _effective_alpha(scenario),
        "engine": scenario.engine,
        "master": scenario.master if scenario.engine == "cosim" else None,
        "stop_time": scenario.stop_time,
        "step": scenario.step,
        "output_interval": scenario.effective_output_interval() or scenario.step,
        "macro_steps": outcome.macro_steps,
        "wall_time_s": time.perf_counter() - wall0,
        "status": outcome.status,
        "t_end": outcome.t_end,
        "message": outcome.message,
        "deflection_ratio_limit": outcome.constants.get(LIMIT_NAME),
        **({} if outcome.step_control is None else {"step_control": outcome.step_control}),
        **(sink.metrics.result() if sink.metrics is not None else {}),
        "parameters": {str(ref): value for ref, value in scenario.values().items()},
        "constants": outcome.constants,
        "warnings": outcome.warnings,
    }
    write_json(out_dir / METRICS_JSON, metrics)
    return metrics


def _effective_alpha(scenario: Scenario) -> float:
    """alpha as run: an override of plant.alpha wins over the scenario's alpha."""
    values = {str(ref): value for ref, value in scenario.values().items()}
    return float(values["plant.alpha"])


def write_json(path: Path, data: Dict[str, object]) -> None:
    """Write through a temporary file renamed into place; non-finite numbers become null."""
    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(clean(data), f, indent=2)
        f.write("\n")
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
