"""One FMI 2.0 co-simulation FMU instance, loaded with fmpy.

`FmuUnit` extracts the FMU, loads its binary, instantiates it with logging on and a logger
callback that keeps the instance's own log lines (a fault message quotes them; routed by
`fmu_log_callbacks`, so several instances in one process each get their own), applies start
values, runs the initialization and frees everything again. The step loop in `master` does not
go through this class: it takes the instance's fmpy functions and ctypes buffers once
(`io_functions`) and calls them directly.
"""
from __future__ import annotations

import ctypes
import shutil
from collections import deque
from pathlib import Path
from typing import Any, Callable, Deque, List, Optional, Sequence, Tuple

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Warning
from fmpy.model_description import ModelDescription, ModelVariable

from .fmu_log_callbacks import InstanceCallbacks

STATUS_NAMES = ("ok", "warning", "discard", "error", "fatal", "pending")

#: Log lines kept per instance (the newest ones; a chatty FMU cannot fill the memory).
LOG_LINES_KEPT = 500
#: Log lines quoted in a fault message.
LOG_LINES_QUOTED = 5


def status_name(status: int) -> str:
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"status {status}"


def can_roll_back(description: ModelDescription) -> bool:
    """Whether an FMU of this model description declares fmi2GetFMUstate / fmi2SetFMUstate, which
    `FmuUnit.save_state` and `FmuUnit.restore_state` call."""
    return bool(description.coSimulation.canGetAndSetFMUstate)


class FmuCallError(Exception):
    """An FMI call returned fmi2Discard, fmi2Error or fmi2Fatal.

    The message names the instance, the FMI function, the simulation time and quotes the
    instance's own log lines, in one line.
    """

    def __init__(self, unit: "FmuUnit", function: str, status: int, time: Optional[float]):
        self.instance = unit.name
        self.function = function
        self.status = status
        self.time = time
        self.log_lines = unit.quoted_log()
        when = "" if time is None else f" at t={time:.12g} s"
        log = f"; FMU log: {' | '.join(self.log_lines)}" if self.log_lines else "; the FMU logged nothing"
        super().__init__(f"{self.instance} returned {unit.api}{status_name(status).capitalize()} "
                         f"from {function}{when}{log}")


class FmuUnit:
    """One instance of an FMI 2.0 FMU file: its model description, binary and log (FMI 3.0:
    `fmu3_unit.Fmu3Unit`; `fmu3_unit.make_unit` picks the class)."""

    #: prefix of the FMI functions and statuses of the messages
    api = "fmi2"

    def __init__(self, name: str, path: Path, description: ModelDescription):
        self.name = name
        self.path = Path(path)
        self.description = description
        self.log: Deque[Tuple[int, str]] = deque(maxlen=LOG_LINES_KEPT)
        self.fmu: Optional[FMU2Slave] = None
        self.last_status = 0
        self._unzip_dir: Optional[str] = None
        self._callbacks: Optional[InstanceCallbacks] = None
        self._initialized = False

    # -- log ---------------------------------------------------------------------------------

    def _on_log(self, env, instance_name: bytes, status: int, category: bytes, message: bytes) -> None:
        text = message.decode("utf-8", "replace").replace("\n", " ").strip() if message else ""
        self.log.append((status, text))

    def quoted_log(self) -> List[str]:
        """The newest lines logged at fmi2Error or worse, else the newest lines of any status; a line
        logged again (a step taken again after its state was set back) is quoted once."""
        serious = [t for s, t in self.log if s >= fmi2Error]
        chosen = list(dict.fromkeys(serious if serious else [t for _, t in self.log]))
        return chosen[-LOG_LINES_QUOTED:]

    def warnings(self) -> List[str]:
        """Lines the instance logged at fmi2Warning or fmi2Discard status."""
        return [f"{self.name}: {t}" for s, t in self.log if fmi2Warning <= s <= fmi2Discard]

    # -- life cycle --------------------------------------------------------------------------

    def instantiate(self) -> None:
        """Extract the FMU, load its binary and call fmi2Instantiate (logging on)."""
        md = self.description
        self._unzip_dir = fmpy.extract(self.path)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip_dir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.name)
        self._callbacks = InstanceCallbacks(self._on_log)   # must outlive the instance
        self.fmu.instantiate(callbacks=self._callbacks.functions, loggingOn=True)

    @property
    def slave(self) -> FMU2Slave:
        """The fmpy instance, for the calls that come after `instantiate`."""
        assert self.fmu is not None, f"{self.name} is used before it is instantiated"
        return self.fmu

    def set_values(self, values: Sequence[Tuple[ModelVariable, Any]]) -> None:
        """Set start values, each with the setter of its FMI type."""
        setters = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                   "Enumeration": self.slave.setInteger, "Boolean": self.slave.setBoolean,
                   "String": self.slave.setString}
        for variable, value in values:
            self.call(f"fmi2Set{variable.type} of {variable.name}", setters[variable.type],
                      [variable.valueReference], [value])

    def initialize(self, start_time: float, stop_time: Optional[float]) -> None:
        """fmi2SetupExperiment (stop_time None: no stop time), fmi2EnterInitializationMode,
        fmi2ExitInitializationMode."""
        self.call("fmi2SetupExperiment", self.slave.setupExperiment, startTime=start_time, stopTime=stop_time)
        self.call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)
        self.call("fmi2ExitInitializationMode", self.slave.exitInitializationMode)
        self._initialized = True

    def read_real(self, variable: ModelVariable) -> float:
        return self.call(f"fmi2GetReal of {variable.name}", self.slave.getReal, [variable.valueReference])[0]

    def call(self, function: str, method, *args, time: Optional[float] = None, **kwargs):
        """Call an fmpy method; a status worse than fmi2Warning becomes an `FmuCallError`."""
        try:
            return method(*args, **kwargs)
        except FMICallException as e:
            raise self.fault(function, e.status, time) from None

    def fault(self, function: str, status: int, time: Optional[float]) -> FmuCallError:
        """Remember that `function` returned `status` and describe it."""
        self.last_status = max(self.last_status, status)
        return FmuCallError(self, function, status, time)

    def save_state(self, time: float):
        """fmi2GetFMUstate: a handle to a copy of the instance's state, freed by `free_state`."""
        return self.call("fmi2GetFMUstate", self.slave.getFMUstate, time=time)

    def restore_state(self, state, time: float) -> None:
        """fmi2SetFMUstate: the instance goes back to the state saved in `state`."""
        self.call("fmi2SetFMUstate", self.slave.setFMUstate, state, time=time)

    def free_state(self, state) -> None:
        self.call("fmi2FreeFMUstate", self.slave.freeFMUstate, state)

    def io_functions(self):
        """The instance handle and fmpy's fmi2SetReal, fmi2GetReal and fmi2DoStep, for the step loop."""
        fmu = self.slave
        return fmu.component, fmu.fmi2SetReal, fmu.fmi2GetReal, fmu.fmi2DoStep

    def bound_real_io(self, set_vr, set_values, get_vr, get_values) -> Tuple[Callable[[], None], Callable[[], None]]:
        """Two functions without arguments: fmi2SetReal of the ctypes arrays `set_vr` and
        `set_values`, fmi2GetReal of `get_vr` into `get_values`, raising FMICallException above
        fmi2Warning as fmpy does. They call the C functions with their arguments converted once,
        without fmpy's dispatch, logging hook (which this project does not set) and per-call
        conversion: the implicit master's tens of feedthrough evaluations per step."""
        dll, component = self.slave.dll, ctypes.c_void_p(self.slave.component)
        c_set_real, c_get_real = dll["fmi2SetReal"], dll["fmi2GetReal"]    # own copies, without argtypes
        set_args = (component, set_vr, ctypes.c_size_t(len(set_vr)), set_values)
        get_args = (component, get_vr, ctypes.c_size_t(len(get_vr)), get_values)

        def set_real() -> None:
            status = c_set_real(*set_args)
            if status > fmi2Warning:
                raise FMICallException("fmi2SetReal", status)

        def get_real() -> None:
            status = c_get_real(*get_args)
            if status > fmi2Warning:
                raise FMICallException("fmi2GetReal", status)

        return set_real, get_real

    def _loaded(self) -> Any:
        """The fmpy instance if one was made (`close` terminates and frees it), else None."""
        return self.fmu

    def _forget_instance(self) -> None:
        self.fmu = None

    def close(self) -> List[str]:
        """Terminate and free the instance, remove the extracted files; returns problems met.

        FMI 2.0 and 3.0 forbid every call after Fatal and Terminate after Error (the same status
        codes in both), so those calls are skipped for an instance that returned them.
        """
        problems: List[str] = []
        fmu = self._loaded()
        if fmu is not None and fmu.component is not None and self.last_status < fmi2Fatal:
            if self._initialized and self.last_status < fmi2Error:
                try:
                    fmu.terminate()
                except FMICallException as e:
                    problems.append(f"{self.name}: {self.api}Terminate returned {status_name(e.status)}")
            fmu.freeInstance()
        self._forget_instance()
        if self._unzip_dir is not None:
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            self._unzip_dir = None
        return problems
