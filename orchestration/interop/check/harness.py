"""An FMU instantiated in this process (`FmpyInstance` for FMI 2.0, `Fmpy3Instance` for FMI 3.0, both
by `open_instance`) and the short runs the checks make of it.

`run_steps` steps through given sizes with given inputs and requires finite outputs; the input
helpers choose legal values that differ from the start values, so that a check sees the FMU react.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple, Union

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.model_description import ModelDescription

from flexarm.orchestration.cosim.fmi3_elements import element_view, start_images
from flexarm.orchestration.cosim.fmu_log_callbacks import InstanceCallbacks
from flexarm.orchestration.cosim.stopped_by_discard import Log, StoppedByDiscard, discard_stop
from flexarm.orchestration.errors import CheckFailed


class FmpyInstance:
    """One instantiated FMI 2.0 co-simulation slave of an FMU, extracted into `work_dir`, recording its log.

    The checks call it through its methods only (`set_real`, `get_real`, `do_step`, the FMU state
    ones), on the value references of `view`, so that an FMI 3.0 FMU (`Fmpy3Instance`) is checked
    by the same code. As a context manager it is closed on exit: terminated and freed, or only
    freed when an exception leaves the block (fmi2Terminate is not allowed after fmi2Error).
    """

    api = "fmi2"

    def __init__(self, fmu: Path, work_dir: Path, instance_name: str = "instance", logging_on: bool = True):
        self.unzip_dir = Path(extract(str(fmu), unzipdir=str(Path(work_dir) / f"{Path(fmu).stem}_{instance_name}")))
        self.model_description = read_model_description(str(self.unzip_dir))
        #: the description whose variables the checks name: the model description itself in FMI 2.0
        self.view: ModelDescription = self.model_description
        self.messages: List[Tuple[int, str, str]] = []
        self._instantiate(instance_name, logging_on)

    def _instantiate(self, instance_name: str, logging_on: bool) -> None:
        self._callbacks = InstanceCallbacks(self._record)
        self.slave: Any = FMU2Slave(guid=self.model_description.guid, unzipDirectory=str(self.unzip_dir),
                                    modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                                    instanceName=instance_name)
        self.slave.instantiate(loggingOn=logging_on, callbacks=self._callbacks.functions)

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
        """A step from t; StoppedByDiscard if the FMU discarded the step and said why, StepFailed
        for any other failed step."""
        mark = len(self.messages)
        try:
            self.slave.doStep(t, h)
        except FMICallException as error:
            raise StoppedByDiscard(discard_stop(error.status, self.log_since(mark), t, api=self.api)) from None

    def vr(self, name: str) -> int:
        """The value reference of variable `name` of `view` (an element's, in FMI 3.0)."""
        return next(v.valueReference for v in self.view.modelVariables if v.name == name)

    def initialize(self, start_time: float = 0.0) -> None:
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        self.slave.setReal(list(vrs), list(values))

    def get_real(self, vrs: Sequence[int]) -> List[float]:
        return list(self.slave.getReal(list(vrs)))

    def reset(self) -> None:
        self.slave.reset()

    def get_state(self) -> Any:
        return self.slave.getFMUstate()

    def set_state(self, state: Any) -> None:
        self.slave.setFMUstate(state)

    def free_state(self, state: Any) -> None:
        self.slave.freeFMUstate(state)

    def serialize_state(self, state: Any) -> bytes:
        return self.slave.serializeFMUstate(state)

    def deserialize_state(self, data: bytes) -> Any:
        return self.slave.deSerializeFMUstate(data)

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


class Fmpy3Instance(FmpyInstance):
    """One instantiated FMI 3.0 co-simulation slave, seen element by element like an FMI 2.0 one.

    `view` is the description split into elements (`cosim.fmi3_elements.element_view`): the
    checks set and get elements (``tau[1]``), and this class writes whole arrays, from an image of
    every settable array (its start values, then what was set), and picks elements out of the
    arrays it gets.
    """

    api = "fmi3"

    def _instantiate(self, instance_name: str, logging_on: bool) -> None:
        self.view = element_view(self.model_description)
        self._images = start_images(self.view)
        self.slave = FMU3Slave(guid=self.model_description.guid, unzipDirectory=str(self.unzip_dir),
                               modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                               instanceName=instance_name)
        self.slave.instantiate(loggingOn=logging_on, logMessage=self._record3)

    def _record3(self, environment, status, category, message):
        self._record(environment, b"", status, category, message)

    def initialize(self, start_time: float = 0.0) -> None:
        self.slave.enterInitializationMode(startTime=start_time)
        self.slave.exitInitializationMode()

    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        touched: Dict[int, None] = {}
        for vr, value in zip(vrs, values):
            element = self.view.elements[vr]
            self._images[element.vr][element.position] = value
            touched[element.vr] = None
        for array in touched:
            self.slave.setFloat64([array], self._images[array])

    def get_real(self, vrs: Sequence[int]) -> List[float]:
        elements = [self.view.elements[vr] for vr in vrs]
        arrays = {element.vr: element.size for element in elements}
        values = {vr: self.slave.getFloat64([vr], size) for vr, size in arrays.items()}
        return [values[element.vr][element.position] for element in elements]

    def get_state(self) -> Any:
        return self.slave.getFMUState()

    def set_state(self, state: Any) -> None:
        self.slave.setFMUState(state)

    def free_state(self, state: Any) -> None:
        self.slave.freeFMUState(state)

    def serialize_state(self, state: Any) -> bytes:
        return self.slave.serializeFMUState(state)

    def deserialize_state(self, data: bytes) -> Any:
        return self.slave.deserializeFMUState(data)


def open_instance(fmu: Path, work_dir: Path, instance_name: str = "instance") -> FmpyInstance:
    """An instance of `fmu`: `Fmpy3Instance` for an FMI 3.0 FMU, else `FmpyInstance`."""
    version = read_model_description(str(fmu), validate=False).fmiVersion
    kind = Fmpy3Instance if str(version).startswith("3.") else FmpyInstance
    return kind(fmu, work_dir, instance_name)


def checked_view(md: ModelDescription) -> ModelDescription:
    """The description whose variables the checks name: FMI 3.0 split into elements, FMI 2.0 as it is."""
    return element_view(md) if str(md.fmiVersion).startswith("3.") else md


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


def default_experiment(md: ModelDescription) -> Tuple[float, float]:
    """(start time, step size) of the FMU's DefaultExperiment; CheckFailed without a step size."""
    experiment = md.defaultExperiment
    if experiment is None or experiment.stepSize is None:
        raise CheckFailed("no DefaultExperiment stepSize")
    return float(experiment.startTime or 0.0), float(experiment.stepSize)


def run_steps(fmu: FmpyInstance, t0: float, sizes: Sequence[float], inputs: Dict[int, float]) -> np.ndarray:
    """Set `inputs` before each step, step through `sizes` from t0; the Real outputs after each step,
    which must be finite (a step the FMU discards ends the run: `FmpyInstance.do_step`)."""
    outputs = [v.valueReference for v in real_outputs(fmu.view)]
    rows, t = [], t0
    for size in sizes:
        if inputs:
            fmu.set_real(list(inputs), list(inputs.values()))
        fmu.do_step(t, size)
        t += size
        rows.append(fmu.get_real(outputs) if outputs else [])
        require_finite(np.array(rows[-1:], dtype=float), [t])
    return np.array(rows, dtype=float)


def require_finite(rows: np.ndarray, times: Union[Sequence[float], np.ndarray]) -> None:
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


def nudged_inputs(md: ModelDescription) -> Dict[int, float]:
    return {v.valueReference: nudged_start(v, k) for k, v in enumerate(real_inputs(md))}
