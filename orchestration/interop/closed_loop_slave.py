"""`ClosedLoop`: the slave of the closed-loop FMU (``ClosedLoop.fmu``, `interop.container`), which runs
this project's master over the loop's three FMUs, nested in its resources, in its own process.

What it runs is read from ``resources/closed_loop.json`` (`CONFIGURATION`, written by
`interop.container`): the nested FMU files (``resources/nested/``), the connections, what to
record, the master and its nominal step h, and the FMU's own variables, each exposing nested
variables: outputs (the plant's y, the controller's tau, ...) and parameters (the case's plant
parameters, the controller's gains, ...), whose values at initialization are the nested FMUs'
start values.

* fmi2ExitInitializationMode plans the system (`cosim.system`) and instantiates and initializes
  the nested FMUs at the host's start time, with the host's stop time (`cosim.stepwise`);
* fmi2DoStep takes any step the host asks for: the master steps on the grid t_0 + k h and
  lands exactly on the host's point (`stepwise.internal_steps`), so a host whose points lie on
  the grid gets the results of ``flexarm run`` with the same master and step;
* a nested fmi2Discard (the arm diverged), or an output that is no longer finite, ends the step
  with fmi2Discard, the reason (the nested FMU's own message) logged at that status; every later
  step is refused the same way until an earlier FMU state is set. A nested fmi2Error or fmi2Fatal
  is an fmi2Error, logged likewise;
* the FMU state is the slave's own (`fmus.base.fmu_state`) with the nested FMUs' serialized
  states, the master's row and its iteration's state (`StepwiseSystem.state`) as internal arrays:
  setting it back, in this instance or another of the same FMU, repeats the same steps exactly;
* fmi2Terminate terminates and frees the nested FMUs (the outputs keep their last values), as
  does freeing or resetting the instance.

An FMU source as well as a module of this package: the FMU carries a renamed copy of the
``flexarm`` modules it uses (``fmus.base``, ``orchestration.errors``, ``orchestration.cosim``
and this module), so it imports them relatively.
"""
from __future__ import annotations

import json
import weakref
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
from pythonfmu.enums import Fmi2Status

from ...fmus.base import FlexarmSlave
from ..cosim.fmu_unit import FmuCallError
from ..cosim.master import StepEnded
from ..cosim.recorder import column_name
from ..cosim.stepwise import StepwiseSystem
from ..cosim.system import Connection, SystemSpec, VariableRef, plan_system
from ..errors import DIVERGED, ConfigurationError

CONFIGURATION = "closed_loop.json"
#: The folder of resources holding the nested FMU files.
NESTED = "nested"
KINDS = {"Real": float, "Integer": int, "Boolean": bool}
#: Prefix of the nested system's part of the internal state.
SYSTEM_STATE = "system."


def _close(holder: List[Optional[StepwiseSystem]]) -> None:
    """Close the system in `holder`, if any (the instance's finalizer, and fmi2Terminate)."""
    system, holder[0] = holder[0], None
    if system is not None:
        system.close()


class ClosedLoop(FlexarmSlave):
    """The closed loop as one FMU (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._configuration = json.loads((Path(self.resources) / CONFIGURATION).read_text())
        self.description = self._configuration["description"]
        self.default_experiment = self._configuration["default_experiment"]
        self._variables: List[Dict[str, Any]] = self._configuration["variables"]
        for variable in self._variables:
            self.declare(variable["name"], variable["causality"], shape=tuple(variable["shape"]),
                         kind=KINDS[variable["type"]], unit=variable.get("unit"), start=variable.get("start"),
                         min=variable.get("min"), max=variable.get("max"), description=variable["description"])
        self._held: List[Optional[StepwiseSystem]] = [None]
        self._ended: Optional[str] = None
        self._columns: List[np.ndarray] = []
        weakref.finalize(self, _close, self._held)

    # -- the nested system ----------------------------------------------------------------------------
    def _spec(self) -> SystemSpec:
        """The nested system with the parameters' current values as the nested FMUs' start values."""
        configuration, nested = self._configuration, Path(self.resources) / NESTED
        values: Dict[VariableRef, Any] = {}
        for variable in self._variables:
            if variable["causality"] == "parameter":
                for source, value in zip(variable["sources"], np.ravel(getattr(self, variable["name"])).tolist()):
                    values[VariableRef.parse(source)] = value
        return SystemSpec(
            instances={name: nested / file for name, file in configuration["instances"].items()},
            connections=[Connection(VariableRef.parse(a), VariableRef.parse(b)) for a, b in configuration["connections"]],
            values=values, record=[VariableRef.parse(r) for r in configuration["record"]],
            record_outputs_of=configuration["record_outputs_of"], start_time=self.start_time)

    def _open(self) -> StepwiseSystem:
        """Plan, instantiate and initialize the nested system; fmi2Error with the reason if that fails."""
        _close(self._held)
        try:
            plan = plan_system(self._spec())
            system = StepwiseSystem(plan, self._configuration["master"], self._configuration["step"], self.stop_time)
        except (ConfigurationError, StepEnded) as error:
            self.reject(f"the closed loop cannot start: {error}")
        self._held[0] = system
        refs = [[VariableRef.parse(source) for source in variable["sources"]] for variable in self._variables]
        self._columns = [np.array([plan.columns.index(column_name(r.instance, r.name)) for r in sources], int)
                         if variable["causality"] == "output" else np.zeros(0, int)
                         for variable, sources in zip(self._variables, refs)]
        self._ended = None
        self._publish(system)
        return system

    def _publish(self, system: StepwiseSystem) -> None:
        """The outputs from the system's row."""
        for variable, columns in zip(self._variables, self._columns):
            if columns.size:
                values = system.view[columns]
                setattr(self, variable["name"], values if variable["shape"] else float(values[0]))

    # -- FMI hooks ------------------------------------------------------------------------------------
    def on_initialize(self) -> None:
        self._open()

    def advance(self, t: float, h: float) -> bool:
        system = self._held[0]
        if system is None:
            self.reject("fmi2DoStep: the nested FMUs are not running (terminated)")
        if self._ended is not None:
            self.log(f"fmi2DoStep refused: {self._ended}; set an earlier FMU state to step on", Fmi2Status.discard)
            return False
        try:
            system.advance(t + h)
        except StepEnded as end:
            reason = f"the closed loop stopped at t = {system.now:.12g} s: {end.message}"
            if end.status != DIVERGED:
                self._ended = reason
                self.reject(reason)
            self._ended = reason
            self.log(reason, Fmi2Status.discard)
            return False
        self._publish(system)
        return True

    def terminate(self) -> None:
        super().terminate()
        _close(self._held)

    def internal_state(self) -> Dict[str, np.ndarray]:
        system = self._held[0]
        if system is None:
            return {}
        state = {SYSTEM_STATE + name: value for name, value in system.state().items()}
        state["ended"] = np.array([self._ended is not None], float)
        return state

    def restore_internal_state(self, state: Dict[str, np.ndarray]) -> None:
        if not state:                      # saved before initialization
            _close(self._held)
            return
        system = self._held[0] if self._held[0] is not None else self._open()
        try:
            system.restore({name[len(SYSTEM_STATE):]: value for name, value in state.items()
                            if name.startswith(SYSTEM_STATE)})
        except (FmuCallError, ValueError, KeyError) as error:
            self.reject(f"fmi2SetFMUstate: the nested system refused the state: {error}")
        self._ended = "the closed loop had stopped when this state was saved" if state["ended"][0] else None
        self._publish(system)
