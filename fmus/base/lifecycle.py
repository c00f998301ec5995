"""The FMI 2.0 co-simulation state machine as a slave sees it, and the checks of its calls.

FMI 3.0 co-simulation has the same states for a slave without clocks and event mode (its
Configuration and Event Modes are not used, see :mod:`.fmi3_slave`); the messages name the
function of the version the host calls (`function_name`).

A slave observes four of the FMI 2.0 states: instantiated (after fmi2Instantiate or fmi2Reset),
initialization (between fmi2EnterInitializationMode and fmi2ExitInitializationMode), stepping and
terminated. A call out of its state, a bad experiment or a bad ``fmi2DoStep`` is the caller's
error (`FmuInputError`).
"""
import math
from typing import Optional

from .validation import FmuInputError

INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = "instantiated", "initialization", "stepping", "terminated"
STATES = (INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED)

#: Relative and absolute tolerance of the communication point check of ``fmi2DoStep``.
TIME_RTOL = 1e-9
TIME_ATOL = 1e-12

#: FMI 3.0 names of the FMI 2.0 functions the messages quote whose names differ in more than the prefix.
FMI3_NAMES = {"SetupExperiment": "EnterInitializationMode", "SetFMUstate": "SetFMUState", "GetFMUstate": "GetFMUState"}


def function_name(api: str, name: str) -> str:
    """FMI function `name` (its FMI 2.0 name without the prefix, e.g. ``DoStep``) as FMI version `api`
    (``fmi2`` or ``fmi3``) calls it, for the messages."""
    return f"fmi2{name}" if api == "fmi2" else f"fmi3{FMI3_NAMES.get(name, name)}"


def require_state(function: str, state: str, *allowed: str) -> None:
    """FmuInputError unless FMI function `function` may be called in `state`."""
    if state not in allowed:
        raise FmuInputError(f"{function} is not allowed in state {state} (allowed in: {', '.join(allowed)})")


def check_experiment(start_time: float, stop_time: Optional[float], function: str = "fmi2SetupExperiment") -> None:
    """FmuInputError unless the start time `function` was given is finite and not after the stop time."""
    if not math.isfinite(start_time) or (stop_time is not None and not stop_time >= start_time):
        raise FmuInputError(f"{function}: invalid start time {start_time!r} / stop time {stop_time!r}")


def check_step(current_time: float, step_size: float, slave_time: float, function: str = "fmi2DoStep") -> None:
    """FmuInputError unless the step size of `function` (fmi2DoStep, fmi3DoStep) is finite and positive and its communication
    point is the slave's time (within TIME_RTOL relative, TIME_ATOL absolute)."""
    if not (math.isfinite(step_size) and step_size > 0.0):
        raise FmuInputError(f"{function}: communication step size {step_size!r} must be finite and > 0")
    tolerance = TIME_RTOL * max(1.0, abs(slave_time)) + TIME_ATOL
    if not (math.isfinite(current_time) and abs(current_time - slave_time) <= tolerance):
        raise FmuInputError(f"{function}: communication point {current_time!r} differs from "
                            f"the slave time {slave_time!r}")
