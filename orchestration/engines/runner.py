"""Run one scenario with an engine and write ``results.csv`` and ``metrics.json``.

`run_scenario` is the library entry point used by the CLI and by anything running several
scenarios (it takes and returns plain values, so it can run in a process pool; give such callers
the FMU files explicitly so workers do not build them concurrently). `interop.ssp_run.run_ssp` runs the
system of an SSP package the same way and writes the same files.

Engines. An engine is a function ``engine(scenario, fmus, sink, progress, stop) -> Outcome``
(`master.Outcome`): it calls ``sink.begin(columns, constants)`` once, then ``sink.row(time,
values)`` per output point, with the column names the co-simulation uses (`recorder`), and
raises `ConfigurationError` for anything wrong before the first step. ``cosim`` runs the FMUs
with `masters.simulate`; ``monolithic`` is `engines.monolithic.simulate` with the same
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
from dataclasses import replace
from pathlib import Path
from typing import Callable, Dict, Mapping, Optional, Sequence, Union

from flexarm.orchestration.cosim import masters
from flexarm.orchestration.cosim.master import Outcome, Row, StopRequest
from flexarm.orchestration.cosim.progress import progress_for
from flexarm.orchestration.cosim.recorder import CsvRecorder
from flexarm.orchestration.cosim.step_control import StepControl
from flexarm.orchestration.cosim.system import SystemSpec, VariableRef, plan_system
from flexarm.orchestration.engines import early_divergence
from flexarm.orchestration.engines.metrics import LIMIT_NAME, LoopMetrics
from flexarm.orchestration.engines.scenarios import ENGINE_NAMES, PLANT, Scenario
from flexarm.orchestration.errors import FAILED, ConfigurationError, ResultsWriteError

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

    def row(self, time: float, values: Row) -> None:
        assert self.recorder is not None and self.metrics is not None, "row before begin"
        self.recorder.write(time, values)
        self.metrics.add(time, values)

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()


def simulate_system(spec: SystemSpec, *, master_name: str, stop_time: float, step: float,
                    output_interval: Optional[float], step_tolerance: Optional[float], sink, progress,
                    stop: StopRequest) -> Outcome:
    """Run `spec` with the co-simulation master `master_name` (`masters.MASTERS`): fixed steps, or with
    step_tolerance the step control on the plant's outputs (on every output in a system without a
    plant instance)."""
    plan = plan_system(spec)
    compare = (PLANT,) if PLANT in spec.instances else ()
    control = None if step_tolerance is None else StepControl(rtol=step_tolerance, compare=compare)
    return masters.simulate(plan, master_name=master_name, stop_time=stop_time, step=step,
                            output_interval=output_interval, sink=sink, progress=progress, stop=stop,
                            step_control=control)


def cosim_engine(scenario: Scenario, fmus: Mapping[str, Path], sink, progress, stop: StopRequest) -> Outcome:
    """The co-simulation of `scenario`; an explicit master's early blow-up is explained in the
    message (`early_divergence`)."""
    outcome = simulate_system(scenario.system(fmus), master_name=scenario.master, stop_time=scenario.stop_time,
                              step=scenario.step, output_interval=scenario.effective_output_interval(),
                              step_tolerance=scenario.step_tolerance, sink=sink, progress=progress, stop=stop)
    early_divergence.explain(scenario, outcome)
    return outcome


def monolithic_engine(scenario: Scenario, fmus: Mapping[str, Path], sink, progress, stop: StopRequest) -> Outcome:
    if importlib.util.find_spec(f"{__package__}.monolithic") is None:
        raise ConfigurationError("the monolithic engine is not part of this installation")
    module = importlib.import_module(f"{__package__}.monolithic")
    return module.simulate(scenario, fmus, sink, progress, stop)


#: Engine name (`scenarios.ENGINE_NAMES`) -> engine function.
ENGINES: Dict[str, Callable[..., Outcome]] = dict(zip(ENGINE_NAMES, (cosim_engine, monolithic_engine)))


def find_fmus(fmu_dir: Optional[Path], fmi_version: str = "2") -> Dict[str, Path]:
    """The FMU files to run: ``*.fmu`` in `fmu_dir` (FMI 2.0 or 3.0, each read as it is), or with None
    the project's FMUs of `fmi_version` (``2`` or ``3``), built into ``build/fmus`` (FMI 3.0:
    ``build/fmus/fmi3``) when missing or stale. Returns {model name: path}."""
    if fmu_dir is None:
        if fmi_version == "3":
            from flexarm.orchestration.packaging.fmi3_build import FMI3_FOLDER, build_fmus3
            return {name: Path(path) for name, path in build_fmus3(DEFAULT_FMU_DIR / FMI3_FOLDER).items()}
        from flexarm.orchestration.packaging.build import ensure_fmus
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
    values = scenario.values()
    settings = {"case": scenario.case, "controller": scenario.controller, "alpha": alpha_as_run(values),
                "engine": scenario.engine, "master": scenario.master if scenario.engine == "cosim" else None,
                "stop_time": scenario.stop_time, "step": scenario.step,
                "output_interval": scenario.effective_output_interval() or scenario.step}
    return run_recorded(out_dir, scenario.name, 0.0, scenario.stop_time, quiet, settings, values,
                         lambda sink, progress, stop: ENGINES[scenario.engine](scenario, fmus, sink, progress, stop))


def run_recorded(out_dir: Path, label: str, start_time: float, stop_time: float, quiet: bool,
                  settings: Dict[str, object], values: Mapping[VariableRef, object],
                  engine: Callable[..., Outcome]) -> Dict[str, object]:
    """Run ``engine(sink, progress, stop)`` writing the results into `out_dir`; write and return the
    metrics: `settings`, how the run ended, the loop metrics, the start values `values`, the inquired
    constants and the warnings."""
    out_dir = Path(out_dir)
    sink = ResultSink(out_dir)
    progress = progress_for(start_time, stop_time, label, quiet)
    stop = StopRequest()
    wall0 = time.perf_counter()
    failure: Optional[ResultsWriteError] = None
    try:
        with stop.on_sigint():
            outcome = engine(sink, progress, stop)
    except ResultsWriteError as error:
        failure, outcome = error, Outcome(FAILED, start_time)
    finally:
        try:
            sink.close()
        except ResultsWriteError as error:
            failure = failure or error
        progress.close()
    if failure is not None:       # the run stops where the kept rows end, and says which file failed
        kept = sink.recorder.kept_time if sink.recorder is not None else None
        outcome = replace(outcome, status=FAILED, message=str(failure),
                          t_end=start_time if kept is None else kept)
    metrics = {
        **settings,
        "macro_steps": outcome.macro_steps,
        "wall_time_s": time.perf_counter() - wall0,
        "status": outcome.status,
        "t_end": outcome.t_end,
        "message": outcome.message,
        "deflection_ratio_limit": outcome.constants.get(LIMIT_NAME),
        **({} if outcome.step_control is None else {"step_control": outcome.step_control}),
        **({} if outcome.iteration is None else {"iteration": outcome.iteration}),
        **(sink.metrics.result() if sink.metrics is not None else {}),
        "parameters": {str(ref): value for ref, value in values.items()},
        "constants": outcome.constants,
        "warnings": outcome.warnings,
    }
    write_json(out_dir / METRICS_JSON, metrics)
    return metrics


def alpha_as_run(values: Mapping[VariableRef, Union[str, float]]) -> Optional[float]:
    """alpha as run: the start value of plant.alpha (an override wins over the scenario's alpha), given
    as text or a number."""
    value = values.get(VariableRef(PLANT, "alpha"))
    return None if value is None else float(value)


def write_json(path: Path, data: Mapping[str, object]) -> None:
    """Write `data` as JSON through `write_text` (atomic; ResultsWriteError naming `path` when it fails);
    non-finite numbers become null."""
    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    write_text(path, json.dumps(clean(data), indent=2) + "\n")


def write_text(path: Path, text: str) -> None:
    """Write `text` (UTF-8) through a temporary file renamed into place, so that a reader sees the old
    file or the whole new one. Raises ResultsWriteError (naming `path`) when the file cannot be
    written (a full disk); an older file stays as it was."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as error:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise ResultsWriteError(path, error) from None
