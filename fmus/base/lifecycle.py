"""The FMI 2.0 co-simulation state machine as a slave sees it, and the checks of its calls.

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


def require_state(function: str, state: str, *allowed: str) -> None:
    """FmuInputError unless FMI function `function` may be called in `state`."""
    if state not in allowed:
        raise FmuInputError(f"{function} is not allowed in state {state} (allowed in: {', '.join(allowed)})")


def check_experiment(start_time: float, stop_time: Optional[float]) -> None:
    """FmuInputError unless fmi2SetupExperiment's start time is finite and not after the stop time."""
    if not math.isfinite(start_time) or (stop_time is not None and not stop_time >= start_time):
        raise FmuInputError(f"fmi2SetupExperiment: invalid start time {start_time!r} / stop time {stop_time!r}")


def check_step(current_time: float, step_size: float, slave_time: float) -> None:
    """FmuInputError unless the step size of fmi2DoStep is finite and positive and its communication
    point is the slave's time (within TIME_RTOL relative, TIME_ATOL absolute)."""
    if not (math.isfinite(step_size) and step_size > 0.0):
        raise FmuInputError(f"fmi2DoStep: communication step size {step_size!r} must be finite and > 0")
    tolerance = TIME_RTOL * max(1.0, abs(slave_time)) + TIME_ATOL
    if not (math.isfinite(current_time) and abs(current_time - slave_time) <= tolerance):
        raise FmuInputError(f"fmi2DoStep: communication point {current_time!r} differs from "
                            f"the slave time {slave_time!r}")
