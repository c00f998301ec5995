"""``flexarm check``: conformance checks of FMUs, one table row per FMU.

Checks (table columns), each ``ok``, ``FAIL``, ``skip`` (cannot run here, e.g. no C compiler) or
``n/a`` (does not apply to this FMU):

* ``validate``  - ``fmpy validate``: schema, names, model structure, start values, units; no problem allowed;
* ``fmi``       - `model_description_problems`: the FMI 2.0 rules fmpy leaves out and the project's policy
  (see there);
* ``c-host``    - the FMU run by a C host without Python (``orchestration/fmi_host.c``): instantiate,
  initialize, steps, fmi2Reset, the same steps again, which must repeat the first run;
* ``simulate``  - ``fmpy simulate`` of its DefaultExperiment (or up to ``--stop-time``, rounded to a
  whole number of DefaultExperiment steps): finite outputs up to the stop time;
* ``lifecycle`` - instantiate, initialize, step, reset, initialize, step (same outputs), terminate, free,
  twice in this process;
* ``var-step``  - canHandleVariableCommunicationStepSize honoured: steps of varying size, half and
  multiples of the default step, accepted, and the outputs at a common time agree with those of
  uniform steps (to 1e-3 relative);
* ``deps``      - the Outputs dependencies of ModelStructure hold: changing an input leaves every output
  that does not list it unchanged;
* ``state``     - with canGetAndSetFMUstate: restoring a state, and a serialized state in a fresh
  instance, repeat the run bit for bit.

An SSP package (``.ssp``, `interop.ssp`) gets two checks, the others read ``n/a``: ``validate``
(the SSD against the SSP 1.0 schema, and planned as a system of the orchestrator) and ``simulate``
(``fmpy.ssp.simulation.simulate_ssp`` of its DefaultExperiment or up to ``--stop-time``).
``flexarm check --all`` adds the closed-loop FMU and the SSP package of every case and controller
(default alpha), written into ``build/closed_loop``; their DefaultExperiment is the paper's 20 s,
so give ``--stop-time`` for a quick check.

A run the FMU itself stops with fmi2Discard and a reason in its log (`cosim.stopped_by_discard`:
the paper's scenarios diverge with the paper's gains) ends a check that steps, which then passes
with the detail "stopped by fmi2Discard at t = ...: <the FMU's message>", the rows before the stop
checked as usual (finite outputs). fmpy 0.3.32's container returns a nested discard as fmi2Error:
the detail names the nested FMU and says so. Any other failed step (fmi2Error, fmi2Fatal, a discard
without a reason) fails the check; ``flexarm check`` lists the stops below the table.

The checks run the FMUs in this process (fmpy) and in child processes (the C host).
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import tempfile
import traceback
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.model_description import ModelDescription
from fmpy.ssp.ssd import read_ssd
from fmpy.validation import validate_fmu

from flexarm.orchestration.cosim.fmu_log_callbacks import InstanceCallbacks
from flexarm.orchestration.cosim.stopped_by_discard import DISCARD, Log, Stop, StoppedByDiscard, discard_stop
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.runner import DEFAULT_FMU_DIR
from flexarm.orchestration.engines.scenarios import CASES, CONTROLLER_MODELS, make_scenario
from flexarm.orchestration.errors import CheckFailed, StepFailed
from flexarm.orchestration.interop.c_host import compile_c_host
from flexarm.orchestration.interop.container import write_container_fmu
from flexarm.orchestration.interop.ssp import FmpyRunLog, read_ssp_system, simulate_with_fmpy, write_ssp
from flexarm.orchestration.packaging.build import ensure_fmus

OK, FAIL, SKIP, NA = "ok", "FAIL", "skip", "n/a"
CHECKS = ("validate", "fmi", "c-host", "simulate", "lifecycle", "var-step", "deps", "state")
#: Steps of the short runs of the c-host, lifecycle, var-step and state checks.
SHORT_RUN_STEPS = 4
#: Step sizes of the var-step check, in default steps; they end at 4 default steps like uniform steps.
VARIABLE_STEPS = (0.5, 1.5, 2.0)
#: Agreement required of the var-step check, relative to each output (an FMU integrating with a
#: tolerance differs by about that tolerance; one ignoring the step sizes by a whole step's change).
VARIABLE_STEP_RTOL = 1e-3
#: Exit status of the C host when a step returned another status than fmi2OK, and what it prints then
#: and for every message of the FMU (see orchestration/fmi_host.c).
HOST_STOPPED = 3
HOST_STOP = re.compile(r"^stopped: fmi2DoStep\((?P<time>[^,]+), [^)]+\) returned status (?P<status>\d+)$", re.M)
HOST_MESSAGE = re.compile(r"^\[[^|\]]*\|(?P<status>\d+)\|[^\]]*\] (?P<text>.*)$")
#: An archive holding this file is an fmpy container FMU, which steps with a fixed internal step.
CONTAINER_CONFIGURATION = "resources/container.json"
#: Where ``flexarm check --all`` writes the closed-loop FMUs and SSP packages.
CLOSED_LOOP_DIR = Path("build") / "closed_loop"
GENERATION_ATTRIBUTES = ("description", "author", "license", "version", "generationTool", "generationDateAndTime")

#: Legal causality/variability pairs and their legal ``initial`` values, the first being the default
#: (FMI 2.0 section 2.2.7; an empty tuple: ``initial`` is not allowed).
_INITIAL = {
    **{("parameter", v): ("exact",) for v in ("fixed", "tunable")},
    **{(c, v): ("calculated", "approx") for c in ("calculatedParameter", "local") for v in ("fixed", "tunable")},
    **{("input", v): () for v in ("discrete", "continuous")},
    **{(c, v): ("calculated", "exact", "approx") for c in ("output", "local") for v in ("discrete", "continuous")},
    **{(c, "constant"): ("exact",) for c in ("output", "local")},
    ("independent", "continuous"): (),
}



@dataclass
class Result:
    status: str
    detail: str = ""
    stop: Optional[Stop] = None     # the run the FMU stopped, for a check that passed that way


# ---------------------------------------------------------------------------------- FMU instances
class FmpyInstance:
    """One instantiated co-simulation slave of an FMU, extracted into `work_dir`, recording its log.

    As a context manager it is closed on exit: terminated and freed, or only freed when an exception
    leaves the block (fmi2Terminate is not allowed after fmi2Error).
    """

    def __init__(self, fmu: Path, work_dir: Path, instance_name: str = "instance", logging_on: bool = True):
        self.unzip_dir = Path(extract(str(fmu), unzipdir=str(Path(work_dir) / f"{Path(fmu).stem}_{instance_name}")))
        self.model_description = read_model_description(str(self.unzip_dir))
        self.messages: List[Tuple[int, str, str]] = []
        self._callbacks = InstanceCallbacks(self._record)
        self.slave = FMU2Slave(guid=self.model_description.guid, unzipDirectory=str(self.unzip_dir),
                               modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                               instanceName=instance_name)
        self.slave.instantiate(loggingOn=logging_on, callbacks=self._callbacks.functions)
        self.is_container = (self.unzip_dir / CONTAINER_CONFIGURATION).is_file()

    def __enter__(self) -> "FmpyInstance":
        return self

    def __exit__(self, kind, error, trace) -> None:
        if kind is None:
            self.close()
        else:
            self.slave.freeInstance()

    def _record(self, env, instance_name, status, category, message):
        self.messages.append((status, (category or b"").decode(), message.decode()))

    def log_since(self, mark: int) -> Log:
        """(status, message) of the messages logged since there were `mark`."""
        return [(status, text) for status, _, text in self.messages[mark:]]

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from t; StoppedByDiscard if the FMU discarded the step and said why, StepFailed
        for any other failed step."""
        mark = len(self.messages)
        try:
            self.slave.doStep(t, h)
        except FMICallException as error:
            raise StoppedByDiscard(discard_stop(error.status, self.log_since(mark), t, self.is_container)) from None

    def vr(self, name: str) -> int:
        return next(v.valueReference for v in self.model_description.modelVariables if v.name == name)

    def initialize(self, start_time: float = 0.0) -> None:
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def real_inputs(md: ModelDescription):
    return [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]


def real_outputs(md: ModelDescription):
    return [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def nudged_start(variable, k: int) -> float:
    """The start value plus 0.1 (k + 1) for the k-th input, unless that leaves [min, max]: small, legal
    and different inputs."""
    value = float(variable.start) + 0.1 * (k + 1)
    inside = (variable.min is None or value >= float(variable.min)) and \
        (variable.max is None or value <= float(variable.max))
    return value if inside else float(variable.start)


def _experiment(md: ModelDescription) -> Tuple[float, float]:
    experiment = md.defaultExperiment
    if experiment is None or experiment.stepSize is None:
        raise CheckFailed("no DefaultExperiment stepSize")
    return float(experiment.startTime or 0.0), float(experiment.stepSize)


def _steps(fmu: FmpyInstance, t0: float, sizes: Sequence[float], inputs: Dict[int, float]) -> np.ndarray:
    """Set `inputs` before each step, step through `sizes` from t0; the Real outputs after each step,
    which must be finite (a step the FMU discards ends the run: `FmpyInstance.do_step`)."""
    outputs = [v.valueReference for v in real_outputs(fmu.model_description)]
    rows, t = [], t0
    for size in sizes:
        if inputs:
            fmu.slave.setReal(list(inputs), list(inputs.values()))
        fmu.do_step(t, size)
        t += size
        rows.append(fmu.slave.getReal(outputs) if outputs else [])
        _require_finite(np.array(rows[-1:], dtype=float), [t])
    return np.array(rows, dtype=float)


def _require_finite(rows: np.ndarray, times: Sequence[float]) -> None:
    """CheckFailed naming the first of `times` whose row of outputs is not finite."""
    bad = ~np.all(np.isfinite(rows.reshape(len(times), -1)), axis=1)
    if np.any(bad):
        raise CheckFailed(f"non-finite outputs at t = {times[int(np.argmax(bad))]:g} s")


def changed_value(variable, delta: float = 0.5) -> float:
    """A legal value of `variable` other than its start value: start + delta or start - delta, or
    between start and a bound when both leave [min, max]."""
    start = float(variable.start)
    low = -math.inf if variable.min is None else float(variable.min)
    high = math.inf if variable.max is None else float(variable.max)
    for value in (start + delta, start - delta):
        if low <= value <= high:
            return value
    return 0.5 * (start + (high if high > start else low))


def _nudged_inputs(md: ModelDescription) -> Dict[int, float]:
    return {v.valueReference: nudged_start(v, k) for k, v in enumerate(real_inputs(md))}


# ---------------------------------------------------------------------------------- modelDescription
def model_description_problems(xml: bytes, container: bool = False) -> List[str]:
    """FMI 2.0 rules fmpy's validation does not check, and the project's policy, on a modelDescription:

    * every legal causality/variability/initial combination (FMI 2.0 section 2.2.7), a start value
      exactly where one is required (initial exact or approx, and every input), continuous only for Real;
    * every Real variable has a unit defined in UnitDefinitions, and its displayUnit, if any, is one of
      that unit's; every variable has a description;
    * ModelStructure: Outputs lists every output once, in order, with dependencies that are inputs,
      ascending, without repetition and matching dependenciesKind; InitialUnknowns lists exactly the
      outputs with initial approx or calculated and the calculated parameters, ascending, with
      dependencies on knowns (inputs, parameters, variables with a start value);
    * description, author, license, version, generationTool and generationDateAndTime are filled;
      a DefaultExperiment with stepSize and stopTime;
    * canHandleVariableCommunicationStepSize is true, except for a `container` FMU (fixed internal
      step), which must declare false.
    """
    problems: List[str] = []
    root = ET.fromstring(xml)
    for attribute in GENERATION_ATTRIBUTES:
        if not (root.get(attribute) or "").strip():
            problems.append(f"fmiModelDescription has no {attribute}")
    experiment = root.find("DefaultExperiment")
    if experiment is None or experiment.get("stepSize") is None or experiment.get("stopTime") is None:
        problems.append("no DefaultExperiment with stepSize and stopTime")
    cosim = root.find("CoSimulation")
    if cosim is None:
        return problems + ["no CoSimulation element"]
    variable_steps = cosim.get("canHandleVariableCommunicationStepSize") == "true"
    if variable_steps == container:
        problems.append(f"canHandleVariableCommunicationStepSize must be {'false' if container else 'true'}"
                        + (" for a container with a fixed internal step" if container else ""))

    units = {u.get("name"): {d.get("name") for d in u.findall("DisplayUnit")}
             for u in root.findall("UnitDefinitions/Unit")}
    variables = root.findall("ModelVariables/ScalarVariable")
    for variable in variables:
        problems += _variable_problems(variable, units)
    problems += _structure_problems(root.find("ModelStructure"), variables)
    return problems


def _variable_problems(variable: ET.Element, units: Dict[str, set]) -> List[str]:
    name = variable.get("name")
    causality = variable.get("causality", "local")
    variability = variable.get("variability", "continuous")
    typed = next(iter(variable), None)
    kind = typed.tag if typed is not None else None
    problems = []
    if not (variable.get("description") or "").strip():
        problems.append(f"{name}: no description")
    if (causality, variability) not in _INITIAL:
        return problems + [f"{name}: causality {causality} with variability {variability} is not allowed"]
    if variability == "continuous" and kind != "Real":
        problems.append(f"{name}: only Real variables can be continuous, not {kind}")
    allowed = _INITIAL[(causality, variability)]
    initial = variable.get("initial")
    if initial is not None and initial not in allowed:
        problems.append(f"{name}: initial {initial} is not allowed for a {variability} {causality}"
                        + (f" (allowed: {', '.join(allowed)})" if allowed else " (no initial allowed)"))
    effective = initial or (allowed[0] if allowed else None)
    has_start = typed is not None and typed.get("start") is not None
    needs_start = effective in ("exact", "approx") or causality == "input"
    if needs_start and not has_start:
        problems.append(f"{name}: {causality} with initial {effective} needs a start value")
    if not needs_start and has_start:
        problems.append(f"{name}: a start value is not allowed with initial {effective}")
    if kind == "Real":
        unit = typed.get("unit")
        if not unit:
            problems.append(f"{name}: a Real variable without unit")
        elif unit not in units:
            problems.append(f"{name}: unit {unit} is not defined in UnitDefinitions")
        elif typed.get("displayUnit") and typed.get("displayUnit") not in units[unit]:
            problems.append(f"{name}: display unit {typed.get('displayUnit')} is not defined for unit {unit}")
    return problems


def _indices(text: Optional[str]) -> Optional[List[int]]:
    return None if text is None else [int(item) for item in text.split()]


def _structure_problems(structure: Optional[ET.Element], variables: List[ET.Element]) -> List[str]:
    if structure is None:
        return ["no ModelStructure"]
    problems = []
    by_index = {i + 1: v for i, v in enumerate(variables)}

    def causality(index):
        return by_index[index].get("causality", "local")

    def is_known_at_initialization(index):
        variable = by_index[index]
        typed = next(iter(variable), None)
        return causality(index) in ("input", "parameter", "independent") or \
            (typed is not None and typed.get("start") is not None)

    expected = {
        "Outputs": [i for i in by_index if causality(i) == "output"],
        "InitialUnknowns": [i for i in by_index if causality(i) == "calculatedParameter" or (
            causality(i) == "output" and by_index[i].get("initial", "calculated") in ("approx", "calculated"))],
    }
    knowns = {"Outputs": lambda i: causality(i) == "input", "InitialUnknowns": is_known_at_initialization}
    for section, wanted in expected.items():
        unknowns = structure.findall(f"{section}/Unknown")
        listed = [int(u.get("index")) for u in unknowns]
        if listed != wanted:
            missing = [by_index[i].get("name") for i in wanted if i not in listed]
            extra = [str(i) for i in listed if i not in wanted]
            problems.append(f"ModelStructure/{section} must list {len(wanted)} variables in index order"
                            + (f"; missing {', '.join(missing[:5])}" if missing else "")
                            + (f"; not expected: index {', '.join(extra[:5])}" if extra else ""))
        for unknown in unknowns:
            problems += _dependency_problems(section, unknown, by_index, knowns[section])
    return problems


def _dependency_problems(section: str, unknown: ET.Element, by_index, is_known: Callable[[int], bool]) -> List[str]:
    index = int(unknown.get("index"))
    name = by_index[index].get("name") if index in by_index else f"index {index}"
    try:
        dependencies = _indices(unknown.get("dependencies"))
    except ValueError:
        return [f"{section} {name}: dependencies {unknown.get('dependencies')!r} are not indices"]
    kinds = unknown.get("dependenciesKind")
    if dependencies is None:
        return [] if kinds is None else [f"{section} {name}: dependenciesKind without dependencies"]
    problems = []
    if kinds is not None and len(kinds.split()) != len(dependencies):
        problems.append(f"{section} {name}: dependencies and dependenciesKind differ in length")
    if dependencies != sorted(set(dependencies)):
        problems.append(f"{section} {name}: dependencies must be ascending without repetition")
    wrong = [i for i in dependencies if i not in by_index or not is_known(i)]
    if wrong:
        problems.append(f"{section} {name}: dependency index {', '.join(map(str, wrong))} is not "
                        + ("an input" if section == "Outputs" else "a known of the initialization"))
    return problems


# ---------------------------------------------------------------------------------- C host
def python_free_environment() -> Dict[str, str]:
    """This process's environment without what would hand a child process Python's location."""
    return {key: value for key, value in os.environ.items()
            if key not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "VIRTUAL_ENV")}


def run_c_host(host: Path, unzip_dir: Path, md: ModelDescription, start: float, step: float, n_steps: int,
               runs: int, inputs: Sequence[Tuple[int, float]], outputs: Sequence[int],
               rejected: Sequence[Tuple[int, float]] = (), environment: Optional[Dict[str, str]] = None,
               timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run the C host (`orchestration/fmi_host.c`) on an extracted FMU, without Python in its
    environment unless `environment` says otherwise."""
    arguments = [str(host), str(unzip_dir), md.coSimulation.modelIdentifier, md.guid, repr(start), repr(step),
                 str(n_steps), str(runs), ",".join(f"{vr}={value!r}" for vr, value in inputs) or "-",
                 ",".join(str(vr) for vr in outputs) or "-"]
    if rejected:
        arguments.append(",".join(f"{vr}={value!r}" for vr, value in rejected))
    return subprocess.run(arguments, capture_output=True, text=True, timeout=timeout,
                          env=python_free_environment() if environment is None else environment)


def host_rows(result: subprocess.CompletedProcess) -> np.ndarray:
    """The host's CSV output as rows of [run, time, outputs...]."""
    lines = result.stdout.strip().splitlines()[1:]
    rows = [[float(field) for field in line.split(",")] for line in lines]
    return np.array(rows, dtype=float) if rows else np.empty((0, 2))


def host_log(result: subprocess.CompletedProcess) -> Log:
    """(status, message) of the FMU's messages in the host's stderr."""
    return [(int(match["status"]), match["text"]) for match in map(HOST_MESSAGE.match, result.stderr.splitlines())
            if match]


def host_stop(result: subprocess.CompletedProcess) -> Tuple[float, int]:
    """(communication point, status) of the step that stopped the host (exit status HOST_STOPPED)."""
    match = HOST_STOP.search(result.stderr)
    if match is None:
        raise CheckFailed(f"the host stopped without saying where: {result.stderr.strip()[-500:]}")
    return float(match["time"]), int(match["status"])


# ---------------------------------------------------------------------------------- the checks
@dataclass
class Subject:
    """One FMU under check and what the checks share."""

    path: Path
    md: ModelDescription
    work_dir: Path
    c_host: Optional[Path]
    stop_time: Optional[float]

    def instance(self, name: str) -> FmpyInstance:
        return FmpyInstance(self.path, self.work_dir, name)

    @property
    def is_container(self) -> bool:
        with zipfile.ZipFile(self.path) as archive:
            return CONTAINER_CONFIGURATION in archive.namelist()


def check_validate(subject: Subject) -> Result:
    problems = validate_fmu(str(subject.path))
    if problems:
        raise CheckFailed("; ".join(problems))
    return Result(OK)


def check_fmi(subject: Subject) -> Result:
    with zipfile.ZipFile(subject.path) as archive:
        problems = model_description_problems(archive.read("modelDescription.xml"), subject.is_container)
    if problems:
        raise CheckFailed("; ".join(problems))
    return Result(OK)


def check_c_host(subject: Subject) -> Result:
    if subject.c_host is None:
        return Result(SKIP, "no C compiler (or not Linux) to build the C host")
    unzip_dir = subject.work_dir / f"{subject.path.stem}_c_host"
    zipfile.ZipFile(subject.path).extractall(unzip_dir)
    start, step = _experiment(subject.md)
    outputs = [v.valueReference for v in real_outputs(subject.md)]
    result = run_c_host(subject.c_host, unzip_dir, subject.md, start, step, SHORT_RUN_STEPS, 2, (), outputs)
    if result.returncode not in (0, HOST_STOPPED):
        raise CheckFailed(f"exit status {result.returncode}: {result.stderr.strip()[-500:]}")
    rows = host_rows(result)
    _require_finite(rows[:, 2:], rows[:, 1])
    if result.returncode == HOST_STOPPED:
        time, status = host_stop(result)
        if rows.size and rows[-1, 0] > 0:
            raise CheckFailed(f"the run after fmi2Reset stopped at t = {time:g} s, the first run did not")
        raise StoppedByDiscard(discard_stop(status, host_log(result), time, subject.is_container))
    first, second = rows[rows[:, 0] == 0, 1:], rows[rows[:, 0] == 1, 1:]
    if len(first) != SHORT_RUN_STEPS + 1 or not np.array_equal(first, second):
        raise CheckFailed("the run after fmi2Reset differs from the first run")
    return Result(OK)


def check_simulate(subject: Subject) -> Result:
    start, step = _experiment(subject.md)
    stop = float(subject.md.defaultExperiment.stopTime)
    if subject.stop_time is not None:
        stop = start + step * max(1, round((subject.stop_time - start) / step))
    progress = dict(time=start, mark=0, recorder=None)

    def step_finished(time, recorder) -> bool:
        # fmpy retries a discarded step of an FMU that does not declare itself terminated: end there
        progress["recorder"] = recorder
        if time <= progress["time"]:
            return False
        progress.update(time=time, mark=len(fmu.messages))
        return True

    stopped = None
    with subject.instance("simulate") as fmu:
        try:
            result = simulate_fmu(str(fmu.unzip_dir), stop_time=stop, model_description=subject.md,
                                  fmu_instance=fmu.slave, terminate=False, step_finished=step_finished)
        except FMICallException as error:   # the container's fmi2Error of a nested discard, or a failure
            stopped = discard_stop(error.status, fmu.log_since(progress["mark"]), progress["time"], fmu.is_container)
            result = progress["recorder"].result() if progress["recorder"] is not None else None
        else:
            end = float(result["time"][-1])
            if not math.isclose(end, stop, rel_tol=1e-9, abs_tol=1e-12):   # fmpy ends a run at a discarded step
                stopped = discard_stop(DISCARD, fmu.log_since(progress["mark"]), end, fmu.is_container)
    names = [v.name for v in real_outputs(subject.md)]
    if result is not None and names:
        _require_finite(np.array([result[name] for name in names], dtype=float).T, result["time"])
    if stopped is not None:
        raise StoppedByDiscard(stopped)
    return Result(OK, f"to {stop:g} s")


def check_lifecycle(subject: Subject) -> Result:
    start, step = _experiment(subject.md)
    for round_ in (1, 2):
        runs = []
        with subject.instance(f"lifecycle{round_}") as fmu:
            for run in range(2):
                if run:
                    fmu.slave.reset()
                fmu.initialize(start)
                runs.append(_steps(fmu, start, [step] * SHORT_RUN_STEPS, {}))
        if not np.array_equal(runs[0], runs[1]):
            raise CheckFailed(f"round {round_}: the run after fmi2Reset differs from the first")
    return Result(OK)


def check_variable_steps(subject: Subject) -> Result:
    if not subject.md.coSimulation.canHandleVariableCommunicationStepSize:
        return Result(NA, "declares fixed communication steps")
    start, step = _experiment(subject.md)
    inputs = _nudged_inputs(subject.md)
    results = []
    for name, sizes in (("uniform", [step] * SHORT_RUN_STEPS), ("varying", [k * step for k in VARIABLE_STEPS])):
        with subject.instance(name) as fmu:
            fmu.initialize(start)
            results.append(_steps(fmu, start, sizes, inputs)[-1])
    uniform, varying = results
    floor = 1e-9 * float(np.max(np.abs(uniform))) if uniform.size else 0.0
    if not np.allclose(varying, uniform, rtol=VARIABLE_STEP_RTOL, atol=floor):
        worst = int(np.argmax(np.abs(varying - uniform) / np.maximum(np.abs(uniform), floor or 1.0)))
        name = real_outputs(subject.md)[worst].name
        raise CheckFailed(f"after steps of {', '.join(f'{k:g}' for k in VARIABLE_STEPS)} x {step:g} s, {name} = "
                          f"{varying[worst]!r}, after uniform steps {uniform[worst]!r}")
    return Result(OK)


def check_dependencies(subject: Subject) -> Result:
    inputs = real_inputs(subject.md)
    if not inputs:
        return Result(NA, "no Real inputs")
    outputs = real_outputs(subject.md)
    listed = {u.variable.name: u.dependencies for u in subject.md.outputs}
    start, _ = _experiment(subject.md)
    wrong = []
    with subject.instance("deps") as fmu:
        fmu.initialize(start)
        reference = fmu.slave.getReal([v.valueReference for v in outputs])
        for variable in inputs:
            fmu.slave.setReal([variable.valueReference], [changed_value(variable)])
            changed = fmu.slave.getReal([v.valueReference for v in outputs])
            fmu.slave.setReal([variable.valueReference], [float(variable.start)])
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
    start, step = _experiment(subject.md)
    inputs = _nudged_inputs(subject.md)
    t1 = start + SHORT_RUN_STEPS * step
    with subject.instance("state") as fmu:
        fmu.initialize(start)
        _steps(fmu, start, [step] * SHORT_RUN_STEPS, inputs)
        state = fmu.slave.getFMUstate()
        first = _steps(fmu, t1, [step] * SHORT_RUN_STEPS, inputs)
        fmu.slave.setFMUstate(state)
        again = _steps(fmu, t1, [step] * SHORT_RUN_STEPS, inputs)
        serialized = fmu.slave.serializeFMUstate(state) if cosim.canSerializeFMUstate else None
        fmu.slave.freeFMUstate(state)
    if not np.array_equal(first, again):
        raise CheckFailed("the run after fmi2SetFMUstate differs")
    if serialized is not None:
        with subject.instance("state_fresh") as fresh:
            restored = fresh.slave.deSerializeFMUstate(serialized)
            fresh.slave.setFMUstate(restored)
            fresh.slave.freeFMUstate(restored)
            continued = _steps(fresh, t1, [step] * SHORT_RUN_STEPS, inputs)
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
    run_log = FmpyRunLog()
    try:
        result = simulate_with_fmpy(subject.path, stop_time=subject.stop_time, run_log=run_log)
    except FMICallException as error:
        if run_log.component is None:           # not a step: instantiation or initialization
            raise
        stopped = discard_stop(error.status, run_log.step_messages(), run_log.time, instance=run_log.component)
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
        c_host = compile_c_host(work_dir) if "c-host" in checks else None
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
            subject = Subject(path, md, work_dir / f"{number}", c_host, stop_time)
            subject.work_dir.mkdir()
            results[path] = {name: _run_one(functions[name], subject) if name in functions else Result(NA)
                             for name in checks}
    return results


def format_report(results: Dict[Path, Dict[str, Result]]) -> str:
    """The table (one row per FMU), then the details of every check that did not pass and of every
    run the FMU stopped (one line for the checks of an FMU that stopped alike)."""
    names = list(next(iter(results.values())).keys()) if results else list(CHECKS)
    label = max([len("FMU")] + [len(p.name) for p in results])
    widths = [max(len(n), 4) for n in names]
    def line(first, cells):
        return "  ".join([first.ljust(label)] + [c.ljust(w) for c, w in zip(cells, widths)]).rstrip()
    lines = [line("FMU", names)] + [line(path.name, [row[n].status for n in names]) for path, row in results.items()]
    details: Dict[Tuple[str, str, str], List[str]] = {}
    for path, row in results.items():
        for name, result in row.items():
            if (result.status in (FAIL, SKIP) or result.stop is not None) and result.detail:
                details.setdefault((path.name, result.status, result.detail), []).append(name)
    notes = [f"{fmu} {', '.join(checks)}: {status}: {detail}" for (fmu, status, detail), checks in details.items()]
    return "\n".join(lines + ([""] + notes if notes else []))


def passed(results: Dict[Path, Dict[str, Result]]) -> bool:
    return all(r.status != FAIL for row in results.values() for r in row.values())


# ---------------------------------------------------------------------------------- command line
def closed_loop_products(fmus: Dict[str, Path], out_dir: Path = CLOSED_LOOP_DIR) -> List[Path]:
    """Write the closed-loop FMU and the SSP package of every case and controller (default alpha)
    into `out_dir`; their paths."""
    products = []
    for case in sorted(CASES):
        for controller in sorted(CONTROLLER_MODELS):
            scenario = make_scenario(case, controller)
            products.append(write_container_fmu(scenario, fmus, out_dir / f"ClosedLoop_{scenario.name}.fmu"))
            products.append(write_ssp(scenario, fmus, out_dir / f"{scenario.name}.ssp"))
    return products


def default_fmus(all_products: bool) -> List[Path]:
    """The project's FMUs (built if missing or stale); with `all_products` also the closed-loop
    FMUs and SSP packages (`closed_loop_products`)."""
    fmus = ensure_fmus(DEFAULT_FMU_DIR)
    return list(fmus.values()) + (closed_loop_products(fmus) if all_products else [])
