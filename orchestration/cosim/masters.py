"""The co-simulation masters by name, and running a system with one of them.

* ``jacobi`` and ``gauss-seidel``: the explicit masters of `master` (the torn inputs held at their
  sources' values from the step's start), optionally with the communication step control of
  `step_control`;
* ``implicit``: `implicit_master`, the torn inputs iterated to the values consistent with the
  step's end, with rollback (its sweeps visit the instances as the Gauss-Seidel master does).
"""
from __future__ import annotations

from typing import Optional

from ..errors import ConfigurationError
from . import master
from .implicit_master import IMPLICIT, ImplicitCoupling
from .master import Outcome, RowSink, StopRequest
from .step_control import StepControl
from .system import SystemPlan

MASTERS = master.MASTERS + (IMPLICIT,)


def simulate(plan: SystemPlan, *, master_name: str, stop_time: float, step: float, output_interval: Optional[float],
             sink: RowSink, progress, stop: StopRequest, step_control: Optional[StepControl] = None) -> Outcome:
    """`master.simulate` with the master `master_name`; step_control: with an explicit master, vary
    the communication step (None: fixed steps)."""
    if master_name not in MASTERS:
        raise ConfigurationError(f"unknown master algorithm '{master_name}' (choose from {', '.join(MASTERS)})")
    if master_name == IMPLICIT:
        if step_control is not None:
            raise ConfigurationError("step control varies the step of the jacobi and gauss-seidel masters; the "
                                     "implicit master keeps the step fixed: choose one")
        return master.simulate(plan, master="gauss-seidel", stop_time=stop_time, step=step,
                               output_interval=output_interval, sink=sink, progress=progress, stop=stop,
                               loop=ImplicitCoupling())
    return master.simulate(plan, master=master_name, stop_time=stop_time, step=step, output_interval=output_interval,
                           sink=sink, progress=progress, stop=stop, loop=step_control)
