"""Communication step control (``flexarm run --step-control``): variable steps with rollback.

The fixed-step master advances by the nominal step h everywhere. With step control, a step of
size s from the communication point t is tried like this:

1. every instance's state is saved (fmi2GetFMUstate), with the output row; the point is
   resolved, so the saved states hold the inputs at t that a Jacobi step starts from;
2. the whole system advances by s (one macro step of the chosen master), giving outputs y1; it
   is set back (fmi2SetFMUstate) and advances by two steps of s/2, giving y2;
3. the step is rejected, the system set back to t and the step tried again with half the size,
   when an instance returned fmi2Discard or an output became non-finite, or when the
   step-doubling estimate of the local error over the compared outputs (the plant's, in the
   paper's loop),

       err = max_i |y1_i - y2_i| / (atol + rtol max(|y1_i|, |y2_i|)),

   exceeds 1;
4. otherwise the step is accepted with y2, the more accurate result, and when err <= 1/4 the
   next step is twice as long, up to h (the local error of a coupling that holds the inputs over
   a step is O(s^2), so doubling s multiplies it by about 4).

Steps are whole multiples of h / 2^MAX_HALVINGS, counted as integers: the points of the output
grid and the stop time are hit exactly (a step is shortened to end on the next of them) and
t = t0 + n h / 2^MAX_HALVINGS is computed without drift. A step of the smallest size cannot be
compared with two halves; it is accepted unless an instance discards it, which ends the run as
diverged. Each accepted step costs three macro steps and the state copies.
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from typing import ClassVar, List, Optional, Sequence, Tuple

from fmpy.fmi2 import fmi2Discard

from ..errors import COMPLETED, DIVERGED, FAILED, INTERRUPTED, ConfigurationError
from .fmu_unit import FmuCallError, can_roll_back
from .master import (
    Outcome,
    Port,
    RowSink,
    StepFault,
    StopRequest,
    macro_step,
    non_finite_message,
    resolve,
    step_failure,
    time_label,
)
from .system import SystemPlan

MAX_HALVINGS = 10
#: err below which the next step is twice as long.
GROW_BELOW = 0.25
DEFAULT_RTOL = 1e-3
DEFAULT_ATOL = 1e-6


@dataclass(frozen=True)
class StepControl:
    """Settings of the step control: tolerances and the instances whose outputs are compared
    (all outputs when `compare` is empty). A `master.StepLoop`."""

    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    compare: Tuple[str, ...] = ()
    rolls_back: ClassVar[bool] = True

    def check(self, plan: SystemPlan) -> None:
        if not all(math.isfinite(x) and x > 0 for x in (self.rtol, self.atol)):
            raise ConfigurationError(f"step control needs tolerances > 0, not rtol {self.rtol}, atol {self.atol}")
        names = [u.name for u in plan.units]
        unknown = [name for name in self.compare if name not in names]
        if unknown:
            raise ConfigurationError(f"step control compares the outputs of unknown instance(s) {', '.join(unknown)}")
        for unit in plan.units:
            if not can_roll_back(unit.description):
                raise ConfigurationError(f"step control needs fmi2GetFMUstate/fmi2SetFMUstate, which {unit.name} "
                                         f"({unit.description.modelName}) does not provide")

    def run(self, ports: List[Port], row, columns: Sequence[str], t0: float, h: float, n_steps: int,
            every: int, gauss_seidel: bool, sink: RowSink, progress, stop: StopRequest) -> Outcome:
        return _ControlledRun(self, ports, row, columns, t0, h, gauss_seidel).run(n_steps, every, sink, progress, stop)


class _Refused(Exception):
    """A step of the smallest size was discarded (or gave a non-finite output): the run diverged."""


NOMINAL = 2 ** MAX_HALVINGS     # the nominal step h, in units of h / 2^MAX_HALVINGS


class _ControlledRun:
    """One run under step control; positions and step sizes in units of h / 2^MAX_HALVINGS."""

    def __init__(self, control: StepControl, ports: List[Port], row, columns: Sequence[str], t0: float,
                 h: float, gauss_seidel: bool):
        self.control, self.ports, self.row, self.columns = control, ports, row, columns
        self.t0, self.unit, self.gauss_seidel = t0, h / NOMINAL, gauss_seidel
        self.compared = [k for k, c in enumerate(columns)
                         if not control.compare or c.split(".", 1)[0] in control.compare]
        self.advance = macro_step(ports, gauss_seidel)
        self.nbytes = ctypes.sizeof(row)
        self.saved = (ctypes.c_double * len(row))()     # the row at the current communication point
        self.single = (ctypes.c_double * len(row))()    # the row after one step of the tried size
        self.position = 0                               # the current communication point
        self.size = NOMINAL                             # the size of the next step, if no output point is nearer
        self.accepted = self.rejected = 0
        self.smallest = self.largest = 0
        self.problem = ""                               # why the last refused step was refused

    def time(self, position: int) -> float:
        return self.t0 + position * self.unit

    def run(self, n_steps: int, every: int, sink: RowSink, progress, stop: StopRequest) -> Outcome:
        end, grid = n_steps * NOMINAL, every * NOMINAL
        row, write = self.row, sink.row
        written = 0

        def ended(status: str, message: str) -> Outcome:
            """End at the current point (the row holds it); write it if it is not yet."""
            if written < self.position:
                write(time_label(self.time(self.position)), row)
            return self._outcome(status, message)

        try:
            resolve(self.ports)
            if not math.isfinite(sum(row)):
                return self._outcome(DIVERGED, non_finite_message(row, self.columns, self.t0))
            write(time_label(self.t0), row)
            while self.position < end:
                self._accepted_step(min(end, (self.position // grid + 1) * grid))
                if self.position % grid == 0 or self.position == end or stop.requested:
                    t = self.time(self.position)
                    write(time_label(t), row)
                    written = self.position
                    progress.update(t)
                    if stop.requested:
                        return self._outcome(INTERRUPTED, f"interrupted by the user at t={time_label(t)} s")
            return self._outcome(COMPLETED, "")
        except _Refused as refused:
            return ended(DIVERGED, f"{refused} (refused at the smallest step, {self.unit:.3g} s)")
        except StepFault as fault:           # an error, not a discard: no retry
            t = self.time(self.position)
            status, message = step_failure(fault, row, self.columns, t, t, self.gauss_seidel)
            ctypes.memmove(row, self.saved, self.nbytes)
            return ended(status, message)
        except FmuCallError as error:        # saving or restoring a state failed
            ctypes.memmove(row, self.saved, self.nbytes)
            return ended(FAILED, str(error))
        except KeyboardInterrupt:            # no handler installed: the rows written are what is kept
            self.position = written
            return self._outcome(INTERRUPTED, "interrupted by the user")
        finally:
            progress.close()

    def _accepted_step(self, boundary: int) -> None:
        """Advance from the current point by the first step that is accepted, ending at `boundary` at most."""
        t = self.time(self.position)
        states = [p.unit.save_state(t) for p in self.ports]
        ctypes.memmove(self.saved, self.row, self.nbytes)
        try:
            while True:
                s = min(self.size, boundary - self.position)
                err = self._try(states, s)
                if err is not None and err <= 1.0:
                    break
                self._restore(states)
                self.rejected += 1
                if s == 1:
                    raise _Refused(self.problem)
                self.size = s // 2
        finally:
            for port, state in zip(self.ports, states):
                port.unit.free_state(state)
        self.accepted += 1
        self.smallest = min(self.smallest or s, s)
        self.largest = max(self.largest, s)
        if err <= GROW_BELOW and s == self.size:
            self.size = min(NOMINAL, 2 * s)
        self.position += s

    def _try(self, states, s: int) -> Optional[float]:
        """Advance by s (by s and by two halves, when s > 1); the error estimate, or None if refused."""
        t, t_end = self.time(self.position), self.time(self.position + s)
        row = self.row
        try:
            self.advance(t, s * self.unit)
            if s > 1 and math.isfinite(sum(row)):
                ctypes.memmove(self.single, row, self.nbytes)
                self._restore(states)
                half = s // 2
                self.advance(t, half * self.unit)
                self.advance(self.time(self.position + half), (s - half) * self.unit)
        except StepFault as fault:
            if fault.error.status != fmi2Discard and math.isfinite(sum(row)):
                raise
            self.problem = step_failure(fault, row, self.columns, t, t_end, self.gauss_seidel)[1]
            return None
        if not math.isfinite(sum(row)):
            self.problem = non_finite_message(row, self.columns, t_end)
            return None
        return self._error() if s > 1 else 0.0

    def _error(self) -> float:
        """The step-doubling estimate err of the module docstring."""
        rtol, atol = self.control.rtol, self.control.atol
        single, double = self.single, self.row
        return max((abs(single[k] - double[k]) / (atol + rtol * max(abs(single[k]), abs(double[k])))
                    for k in self.compared), default=0.0)

    def _restore(self, states) -> None:
        t = self.time(self.position)
        for port, state in zip(self.ports, states):
            port.unit.restore_state(state, t)
        ctypes.memmove(self.row, self.saved, self.nbytes)

    def _outcome(self, status: str, message: str) -> Outcome:
        statistics = {"rtol": self.control.rtol, "atol": self.control.atol, "compared": list(self.control.compare),
                      "accepted_steps": self.accepted, "rejected_steps": self.rejected,
                      "smallest_step": self.smallest * self.unit or None, "largest_step": self.largest * self.unit or None}
        return Outcome(status, time_label(self.time(self.position)), message, self.accepted, step_control=statistics)
