"""The checks of `flexarm check` (one function per table column, listed in the package docstring)
and `check_fmus`, which runs them on FMU and SSP files: a check returns a `Result` or raises
CheckFailed, StepFailed or StoppedByDiscard, and any other exception is a failed check, not a crash.
"""
from __future__ import annotations

import math
import tempfile
import traceback
import zipfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Sequence, TypedDict

import numpy as np
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.model_description import ModelDescription
from fmpy.ssp.ssd import read_ssd
from fmpy.validation import validate_fmu

from flexarm.orchestration.cosim.stopped_by_discard import DISCARD, Stop, StoppedByDiscard, discard_stop
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.errors import CheckFailed, StepFailed
from flexarm.orchestration.interop.c_host import (
    HOST_STOPPED,
    compile_c_host,
    compile_c_host3,
    host_log,
    host_rows,
    host_stop,
    run_c_host,
)
from flexarm.orchestration.interop.check.fmi3_rules import fmi3_model_description_problems
from flexarm.orchestration.interop.check.fmi_rules import model_description_problems
from flexarm.orchestration.interop.check.harness import (
    FmpyInstance,
    changed_value,
    checked_view,
    default_experiment,
    nudged_inputs,
    open_instance,
    real_inputs,
    real_outputs,
    require_finite,
    run_steps,
)
from flexarm.orchestration.interop.ssp import FmpyRunLog, fmpy_cannot_simulate, read_ssp_system, simulate_with_fmpy

OK, FAIL, SKIP, NA = "ok", "FAIL", "skip", "n/a"
CHECKS = ("validate", "fmi", "c-host", "simulate", "lifecycle", "var-step", "deps", "state")
#: Steps of the short runs of the c-host, lifecycle, var-step and state checks.
SHORT_RUN_STEPS = 4
#: Step sizes of the var-step check, in default steps; they end at 4 default steps like uniform steps.
VARIABLE_STEPS = (0.5, 1.5, 2.0)
#: Agreement required of the var-step check, relative to each output (an FMU integrating with a
#: tolerance differs by about that tolerance; one ignoring the step sizes by a whole step's change).
VARIABLE_STEP_RTOL = 1e-3


@dataclass
class Result:
    status: str
    detail: str = ""
    stop: Optional[Stop] = None     # the run the FMU stopped, for a check that passed that way


@dataclass
class Subject:
    """One FMU under check and what the checks share: `md` its model description, `view` the one
    whose variables the checks name (`harness.checked_view`: an FMI 3.0 FMU's split into elements);
    `c_hosts` the compiled C host of each FMI version (``fmi2``, ``fmi3``), None where it cannot be built."""

    path: Path
    md: ModelDescription
    work_dir: Path
    c_hosts: Dict[str, Optional[Path]]
    stop_time: Optional[float]

    @cached_property
    def view(self) -> ModelDescription:
        return checked_view(self.md)

    @property
    def api(self) -> str:
        return "fmi3" if str(self.md.fmiVersion).startswith("3.") else "fmi2"

    def instance(self, name: str) -> FmpyInstance:
        return open_instance(self.path, self.work_dir, name)


def check_validate(subject: Subject) -> Result:
    problems = validate_fmu(str(subject.path))
    if problems:
        raise CheckFailed("; ".join(problems))
    return Result(OK)


def check_fmi(subject: Subject) -> Result:
    with zipfile.ZipFile(subject.path) as archive:
        xml = archive.read("modelDescription.xml")
    problems = fmi3_model_description_problems(xml) if subject.api == "fmi3" else model_description_problems(xml)
    if problems:
        raise CheckFailed("; ".join(problems))
    return Result(OK)


def check_c_host(subject: Subject) -> Result:
    host = subject.c_hosts.get(subject.api)
    if host is None:
        return Result(SKIP, "no C compiler (or not Linux) to build the C host")
    unzip_dir = subject.work_dir / f"{subject.path.stem}_c_host"
    zipfile.ZipFile(subject.path).extractall(unzip_dir)
    start, step = default_experiment(subject.md)
    outputs = [v.valueReference for v in real_outputs(subject.view)]
    result = run_c_host(host, unzip_dir, subject.view, start, step, SHORT_RUN_STEPS, 2, (), outputs)
    if result.returncode not in (0, HOST_STOPPED):
        raise CheckFailed(f"exit status {result.returncode}: {result.stderr.strip()[-500:]}")
    rows = host_rows(result)
    require_finite(rows[:, 2:], rows[:, 1])
    if result.returncode == HOST_STOPPED:
        time, status = host_stop(result)
        if rows.size and rows[-1, 0] > 0:
            raise CheckFailed(f"the run after {subject.api}Reset stopped at t = {time:g} s, the first run did not")
        raise StoppedByDiscard(discard_stop(status, host_log(result), time, api=subject.api))
    first, second = rows[rows[:, 0] == 0, 1:], rows[rows[:, 0] == 1, 1:]
    if len(first) != SHORT_RUN_STEPS + 1 or not np.array_equal(first, second):
        raise CheckFailed(f"the run after {subject.api}Reset differs from the first run")
    return Result(OK)


class _Progress(TypedDict):
    """How far fmpy's simulate_fmu got (`check_simulate`): the last step's end, the number of messages
    logged until then, and fmpy's recorder of the results."""
    time: float
    mark: int
    recorder: Any


def check_simulate(subject: Subject) -> Result:
    start, step = default_experiment(subject.md)
    stop = float(subject.md.defaultExperiment.stopTime)
    if subject.stop_time is not None:
        stop = start + step * max(1, round((subject.stop_time - start) / step))
    progress: _Progress = {"time": start, "mark": 0, "recorder": None}

    def step_finished(time, recorder) -> bool:
        # fmpy retries a discarded step of an FMU that does not declare itself terminated: end there
        progress["recorder"] = recorder
        if time <= progress["time"]:
            return False
        progress["time"], progress["mark"] = time, len(fmu.messages)
        return True

    stopped: Optional[Stop] = None
    with subject.instance("simulate") as fmu:
        try:
            result = simulate_fmu(str(fmu.unzip_dir), stop_time=stop, model_description=subject.md,
                                  fmu_instance=fmu.slave, terminate=False, step_finished=step_finished)
        except FMICallException as error:   # a discard fmpy raises, or a failure
            stopped = discard_stop(error.status, fmu.log_since(progress["mark"]), progress["time"], api=fmu.api)
            result = progress["recorder"].result() if progress["recorder"] is not None else None
        else:
            end = float(result["time"][-1])
            if not math.isclose(end, stop, rel_tol=1e-9, abs_tol=1e-12):   # fmpy ends a run at a discarded step
                stopped = discard_stop(DISCARD, fmu.log_since(progress["mark"]), end, api=fmu.api)
    names = [v.name for v in real_outputs(subject.md)]   # FMI 3.0: whole arrays, a column per element
    if result is not None and names:
        require_finite(np.concatenate([np.asarray(result[name], dtype=float).reshape(len(result), -1)
                                       for name in names], axis=1), result["time"])
    if stopped is not None:
        raise StoppedByDiscard(stopped)
    return Result(OK, f"to {stop:g} s")


def check_lifecycle(subject: Subject) -> Result:
    start, step = default_experiment(subject.md)
    for round_ in (1, 2):
        runs = []
        with subject.instance(f"lifecycle{round_}") as fmu:
            for run in range(2):
                if run:
                    fmu.reset()
                fmu.initialize(start)
                runs.append(run_steps(fmu, start, [step] * SHORT_RUN_STEPS, {}))
        if not np.array_equal(runs[0], runs[1]):
            raise CheckFailed(f"round {round_}: the run after {subject.api}Reset differs from the first")
    return Result(OK)


def check_variable_steps(subject: Subject) -> Result:
    if not subject.md.coSimulation.canHandleVariableCommunicationStepSize:
        return Result(NA, "declares fixed communication steps")
    start, step = default_experiment(subject.md)
    inputs = nudged_inputs(subject.view)
    results = []
    for name, sizes in (("uniform", [step] * SHORT_RUN_STEPS), ("varying", [k * step for k in VARIABLE_STEPS])):
        with subject.instance(name) as fmu:
            fmu.initialize(start)
            results.append(run_steps(fmu, start, sizes, inputs)[-1])
    uniform, varying = results
    floor = 1e-9 * float(np.max(np.abs(uniform))) if uniform.size else 0.0
    if not np.allclose(varying, uniform, rtol=VARIABLE_STEP_RTOL, atol=floor):
        worst = int(np.argmax(np.abs(varying - uniform) / np.maximum(np.abs(uniform), floor or 1.0)))
        name = real_outputs(subject.view)[worst].name
        raise CheckFailed(f"after steps of {', '.join(f'{k:g}' for k in VARIABLE_STEPS)} x {step:g} s, {name} = "
                          f"{varying[worst]!r}, after uniform steps {uniform[worst]!r}")
    return Result(OK)


def check_dependencies(subject: Subject) -> Result:
    inputs = real_inputs(subject.view)
    if not inputs:
        return Result(NA, "no Real inputs")
    outputs = real_outputs(subject.view)
    listed = {u.variable.name: u.dependencies for u in subject.view.outputs}
    start, _ = default_experiment(subject.md)
    wrong = []
    with subject.instance("deps") as fmu:
        fmu.initialize(start)
        reference = fmu.get_real([v.valueReference for v in outputs])
        for variable in inputs:
            fmu.set_real([variable.valueReference], [changed_value(variable)])
            changed = fmu.get_real([v.valueReference for v in outputs])
            fmu.set_real([variable.valueReference], [float(variable.start)])
            for output, before, after in zip(outputs, reference, changed):
                dependencies = listed.get(output.name)
                declared = dependencies is None or variable in dependencies
                if before != after and not declared:
                    wrong.append(f"{output.name} changes with {variable.name}")
    if wrong:
        raise CheckFailed("undeclared direct dependencies: " + ", ".join(wrong[:5]))
    return Result(OK)


def check_state(subject: Subject) -> Result:
    cosim = subject.md.coSimulation
    if not cosim.canGetAndSetFMUstate:
        return Result(NA, "declares no FMU state")
    start, step = default_experiment(subject.md)
    inputs = nudged_inputs(subject.view)
    t1 = start + SHORT_RUN_STEPS * step
    with subject.instance("state") as fmu:
        fmu.initialize(start)
        run_steps(fmu, start, [step] * SHORT_RUN_STEPS, inputs)
        state = fmu.get_state()
        first = run_steps(fmu, t1, [step] * SHORT_RUN_STEPS, inputs)
        fmu.set_state(state)
        again = run_steps(fmu, t1, [step] * SHORT_RUN_STEPS, inputs)
        serialized = fmu.serialize_state(state) if cosim.canSerializeFMUstate else None
        fmu.free_state(state)
    if not np.array_equal(first, again):
        raise CheckFailed(f"the run after {subject.api}SetFMUState differs")
    if serialized is not None:
        with subject.instance("state_fresh") as fresh:
            restored = fresh.deserialize_state(serialized)
            fresh.set_state(restored)
            fresh.free_state(restored)
            continued = run_steps(fresh, t1, [step] * SHORT_RUN_STEPS, inputs)
        if not np.array_equal(first, continued):
            raise CheckFailed("a fresh instance with the deserialized state continues differently")
    return Result(OK)


CHECK_FUNCTIONS: Dict[str, Callable[[Subject], Result]] = {
    "validate": check_validate, "fmi": check_fmi, "c-host": check_c_host, "simulate": check_simulate,
    "lifecycle": check_lifecycle, "var-step": check_variable_steps, "deps": check_dependencies,
    "state": check_state,
}


def check_ssp_validate(subject: Subject) -> Result:
    try:
        read_ssd(str(subject.path))
    except Exception as error:
        raise CheckFailed(str(error).replace("\n", " "))
    plan_system(read_ssp_system(subject.path, subject.work_dir / "ssp").spec)
    return Result(OK)


def check_ssp_simulate(subject: Subject) -> Result:
    problem = fmpy_cannot_simulate(subject.path)
    if problem is not None:
        return Result(NA, problem)
    run_log = FmpyRunLog()
    try:
        result = simulate_with_fmpy(subject.path, stop_time=subject.stop_time, run_log=run_log)
    except FMICallException as error:
        if run_log.component is None or run_log.time is None:   # not a step: instantiation or initialization
            raise                                                # (a step sets both)
        stopped: Optional[Stop] = discard_stop(error.status, run_log.step_messages(), run_log.time,
                                               instance=run_log.component)
    else:
        stopped = None
    if run_log.non_finite is not None:
        raise CheckFailed(f"non-finite output {run_log.non_finite}")
    if stopped is not None:
        raise StoppedByDiscard(stopped)
    return Result(OK, f"to {result['time'][-1]:g} s (fmpy labels a row with the time before its step)")


SSP_CHECK_FUNCTIONS: Dict[str, Callable[[Subject], Result]] = {
    "validate": check_ssp_validate, "simulate": check_ssp_simulate}


def _run_one(function: Callable[[Subject], Result], subject: Subject) -> Result:
    try:
        return function(subject)
    except StoppedByDiscard as stopped:
        return Result(OK, str(stopped), stopped.stop)
    except (CheckFailed, StepFailed) as failure:
        return Result(FAIL, str(failure))
    except Exception as error:   # an FMU call that failed, an unreadable file: a failed check, not a crash
        last = traceback.extract_tb(error.__traceback__)[-1]
        return Result(FAIL, f"{type(error).__name__}: {error} ({Path(last.filename).name}:{last.lineno})")


def check_fmus(paths: Sequence[Path], stop_time: Optional[float] = None,
               checks: Sequence[str] = CHECKS) -> Dict[Path, Dict[str, Result]]:
    """Run `checks` on every FMU of `paths`; {path: {check: Result}}."""
    results: Dict[Path, Dict[str, Result]] = {}
    with tempfile.TemporaryDirectory(prefix="flexarm_check_") as work:
        work_dir = Path(work)
        c_hosts = {"fmi2": compile_c_host(work_dir), "fmi3": compile_c_host3(work_dir)} if "c-host" in checks else {}
        for number, path in enumerate(map(Path, paths)):
            functions = CHECK_FUNCTIONS
            if path.suffix.lower() == ".ssp":
                md, functions = None, SSP_CHECK_FUNCTIONS
            else:
                try:   # unvalidated: validation is a check of its own, and the others need not wait for it
                    md = read_model_description(str(path), validate=False)
                except Exception as error:
                    results[path] = {name: Result(FAIL, f"cannot read the FMU: {error}") for name in checks}
                    continue
            subject = Subject(path, md, work_dir / f"{number}", c_hosts, stop_time)
            subject.work_dir.mkdir()
            results[path] = {name: _run_one(functions[name], subject) if name in functions else Result(NA)
                             for name in checks}
    return results
