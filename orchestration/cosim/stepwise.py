"""A system stepped one host communication step at a time by one of the masters, its state saved and
restored: what the closed-loop FMU (`interop.closed_loop_slave`) runs inside.

`StepwiseSystem` instantiates and initializes the FMUs of a plan as `master.simulate` does and
resolves the start point. `StepwiseSystem.advance` then takes a host's communication step, from
the system's time to any later point, in steps of the master on the grid t_0 + k h of the
nominal step h (`internal_steps`): a step to every grid point inside, then one to the host's
point, shorter than h where that point is off the grid (a point within `master.GRID_RTOL` h of a
grid point is that grid point). On the grid, the FMUs are called with exactly the arguments of
`master.simulate` (t_0 + k h and h), so a host whose points lie on the grid, whatever its step,
gets the results of a run of the same master and step, bit for bit.

`StepwiseSystem.state` is everything the next step depends on: the FMUs' serialized states
(fmi2GetFMUstate, fmi2SerializeFMUstate), the output row, the system's time and, for the implicit
master, its iteration's state (`implicit_master._ImplicitRun.state`), as named float64 arrays;
`StepwiseSystem.restore` sets it back (fmi2DeSerializeFMUstate, fmi2SetFMUstate), so stepping on
repeats the same steps exactly. Every FMU must declare canGetAndSetFMUstate and
canSerializeFMUstate for that (`can_save_state`); the FMUs are always told that an earlier state
may be set again (noSetFMUStatePriorToCurrentPoint false).

This package imports relatively only (and ``..errors``): the closed-loop FMU carries a copy of it.
"""
from __future__ import annotations

import ctypes
import math
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from ..errors import ConfigurationError
from .fmu_unit import FmuUnit
from .implicit_master import IMPLICIT, ImplicitCoupling
from .master import GRID_RTOL, MASTERS, begin_point, checked_step, make_ports, set_up
from .system import SystemPlan

STEPWISE_MASTERS = MASTERS + (IMPLICIT,)
#: Prefixes of the names in `StepwiseSystem.state`.
FMU_STATE, MASTER_STATE = "fmu.", "master."


def internal_steps(t0: float, h: float, now: float, end: float) -> List[Tuple[float, float, float]]:
    """(t, step, t_next) of the steps from `now` to `end` (> now) on the grid t0 + k h (module
    docstring): t_next is the grid point t0 + k h itself where it ends a step on the grid, and a step
    that starts on the grid and ends on it is h exactly."""
    tolerance = GRID_RTOL * h
    k = math.floor((now - t0 + tolerance) / h) + 1           # the first grid point after now
    steps, t = [], now
    while True:
        grid = t0 + k * h
        on_grid = t == t0 + (k - 1) * h
        if grid >= end - tolerance:
            t_next = grid if abs(grid - end) <= tolerance else end
            steps.append((t, h if on_grid and t_next == grid else t_next - t, t_next))
            return steps
        steps.append((t, h if on_grid else grid - t, grid))
        t, k = grid, k + 1


def can_save_state(plan: SystemPlan) -> List[str]:
    """The instances of `plan` whose FMU does not declare both fmi2GetFMUstate / fmi2SetFMUstate and
    the state's serialization."""
    return [u.name for u in plan.units
            if not (u.description.coSimulation.canGetAndSetFMUstate and u.description.coSimulation.canSerializeFMUstate)]


def _as_floats(data: bytes) -> np.ndarray:
    """`data` as float64 words (zero-padded), its length first: kept bit for bit by `_as_bytes`."""
    padded = data + bytes(-len(data) % 8)
    return np.concatenate([[float(len(data))], np.frombuffer(padded, dtype="<f8")])


def _as_bytes(words: np.ndarray) -> bytes:
    length = int(words[0])
    if not 0 <= length <= 8 * (len(words) - 1):
        raise ValueError(f"a serialized FMU state of {length} bytes does not fit in {len(words) - 1} words")
    return np.ascontiguousarray(words[1:], dtype="<f8").tobytes()[:length]


class StepwiseSystem:
    """The FMUs of `plan`, instantiated and initialized, at the start point (module docstring).

    master: a name of `STEPWISE_MASTERS`; step: the nominal step h; stop_time: the FMUs' stop time
    (None: none). Raises ConfigurationError for anything that goes wrong before the first step
    (the FMUs are closed again), `master.StepEnded` if the start point is not finite.
    """

    def __init__(self, plan: SystemPlan, master: str, step: float, stop_time: Optional[float] = None):
        if master not in STEPWISE_MASTERS:
            raise ConfigurationError(f"unknown master algorithm '{master}' (choose from {', '.join(STEPWISE_MASTERS)})")
        if not (math.isfinite(step) and step > 0):
            raise ConfigurationError(f"the step must be a positive number, not {step}")
        missing = can_save_state(plan)
        if missing:
            raise ConfigurationError(f"{', '.join(missing)}: the FMU cannot save and serialize its state "
                                     f"(canGetAndSetFMUstate, canSerializeFMUstate)")
        coupling = ImplicitCoupling() if master == IMPLICIT else None
        if coupling is not None:
            coupling.check(plan)
        self.plan, self.t0, self.h = plan, plan.start_time, step
        self.now = plan.start_time
        self.units = [FmuUnit(u.name, u.path, u.description) for u in plan.units]
        try:
            self.constants = set_up(plan, self.units, stop_time)
            self.row = (ctypes.c_double * len(plan.columns))()
            self.view = np.ctypeslib.as_array(self.row)
            ports = make_ports(plan, self.units, self.row, rolls_back=True)
            self._implicit = None if coupling is None else coupling.stepwise(ports, self.row, plan.columns,
                                                                                self.t0, step)
            self._step: Callable[[float, float, float], None] = (
                checked_step(ports, self.row, plan.columns, master == "gauss-seidel") if self._implicit is None
                else self._implicit.take_step)
            begin_point(ports, self.row, plan.columns, self.t0)
        except BaseException:
            self.close()
            raise

    def advance(self, end: float) -> None:
        """Step from the system's time to `end` (`internal_steps`); `master.StepEnded` when a step ends
        the run, the system's time then being the last consistent point."""
        for t, h, t_next in internal_steps(self.t0, self.h, self.now, end):
            self._step(t, h, t_next)
            self.now = t_next

    # -- state ---------------------------------------------------------------------------------------
    def state(self) -> Dict[str, np.ndarray]:
        """The system's state (module docstring)."""
        state = {"row": self.view.copy(), "now": np.array([self.now])}
        for unit in self.units:
            handle = unit.save_state(self.now)
            try:
                data = unit.call("fmi2SerializeFMUstate", unit.slave.serializeFMUstate, handle, time=self.now)
            finally:
                unit.free_state(handle)
            state[FMU_STATE + unit.name] = _as_floats(bytes(data))
        if self._implicit is not None:
            state.update({MASTER_STATE + k: v for k, v in self._implicit.state().items()})
        return state

    def restore(self, state: Dict[str, np.ndarray]) -> None:
        """Set back a `state` of this system (`FmuCallError` if an FMU refuses its part)."""
        now = float(state["now"][0])
        for unit in self.units:
            data = _as_bytes(state[FMU_STATE + unit.name])
            handle = unit.call("fmi2DeSerializeFMUstate", unit.slave.deSerializeFMUstate, data, time=now)
            try:
                unit.restore_state(handle, now)
            finally:
                unit.free_state(handle)
        self.view[:] = state["row"]
        self.now = now
        if self._implicit is not None:
            self._implicit.restore({k[len(MASTER_STATE):]: v for k, v in state.items() if k.startswith(MASTER_STATE)})

    def close(self) -> List[str]:
        """Terminate and free the FMUs; the problems met (`FmuUnit.close`)."""
        return [problem for unit in self.units for problem in unit.close()]
