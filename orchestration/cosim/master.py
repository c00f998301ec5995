"""Master algorithms and the fixed-step co-simulation loop (`step_control` varies the step).

Every instance advances from t_k to t_{k+1} = t_0 + (k+1) h (computed from k, so no drift).
A communication point is resolved in one pass over the instances in the order of
`system.SystemPlan.order` (direct-feedthrough order): the inputs of an instance fed by instances
earlier in the order are set, then its outputs are got, so an output that depends directly on an
input is read after that input is set. After the pass the remaining inputs, fed by the same or a
later instance (outputs that were not yet got when the instance was visited; by the order, no
output depends directly on them), are set too. Every instance then holds all its inputs at the
communication point.

* ``jacobi``: every instance steps from t_k with its inputs equal to the outputs at t_k (so the
  order of the fmi2DoStep calls does not matter); then the communication point t_{k+1} is
  resolved as above.
* ``gauss-seidel``: one sweep per step in that order: set the inputs of an instance from the
  outputs already at t_{k+1} (instances stepped earlier in the sweep) or still at t_k (the
  others), step it, get its outputs. An instance stepped after the producers of its inputs is
  thus driven by inputs at t_{k+1}; the loop is broken at outputs that do not depend on inputs
  (for the paper's loop: trajectory and plant first, then the controller, whose torque at
  t_{k+1} is computed from the plant output at t_{k+1}, while the plant steps with the torque
  at t_k in both algorithms).

Both are first-order accurate in h for a closed loop of state-space units and agree as h -> 0.

Hot path: all outputs of all instances live in one ctypes array (the output row, also the CSV
row), each instance fills its slice with one fmi2GetReal and takes its inputs with one
fmi2SetReal (two for an instance fed from both sides of it in the order, when resolving a
communication point) from a ctypes buffer filled by index; nothing is looked up by name while
stepping. The Gauss-Seidel steps between two output rows run in C (`native_steps`: the same calls
in the same order, one Python call per row instead of several per step), where the library can be
compiled; Ctrl-C is then honoured at the next output row.

Ends of a run: ``completed``; ``diverged`` when an instance returns fmi2Discard or an output
becomes non-finite, also when that output reached another instance's inputs first and was refused
there (a result: the rows up to the last consistent point are kept); ``failed``
when an instance returns fmi2Error or fmi2Fatal (message naming instance, time, FMU log);
``interrupted`` on Ctrl-C (the loop stops at the end of the current step). In every case the
last consistent communication point is written to the sink even when it is off the output grid.
An FMI 3.0 instance allowed to return early (`fmu3_unit.EarlyReturned`: the plant stopping where
the arm diverges) ends the run as ``diverged`` at the time it returned at (the outcome's t_end);
the rows stop at the last consistent communication point before it, since at that time only the
instance that returned early is there (the others are still at, or already past, the step's start).
"""
from __future__ import annotations

import ctypes
import math
import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import AbstractSet, Callable, Dict, Iterator, List, Optional, Protocol, Sequence, Set, Tuple, Union

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard, fmi2False, fmi2True

from ..errors import COMPLETED, DIVERGED, FAILED, INTERRUPTED, ConfigurationError
from .fmu3_unit import EarlyReturned, make_unit
from .fmu_unit import FmuCallError, FmuUnit, status_name
from .native_steps import NOT_FINITE, GaussSeidelSteps
from .system import SystemPlan

MASTERS = ("jacobi", "gauss-seidel")

#: Relative tolerance for "stop time (output interval) is a whole number of steps".
GRID_RTOL = 1e-9


# One output row as the sinks receive it: a sequence, or the ctypes array a master fills in place
# (indexed and iterated as one).
Row = Union[Sequence[float], "ctypes.Array[ctypes.c_double]"]


class RowSink(Protocol):
    """Receives the results of a run, whatever engine computes them."""

    def begin(self, columns: Sequence[str], constants: Dict[str, float]) -> None:
        """Called once before the first row: the column names (without time) and the inquired values."""

    def row(self, time: float, values: Row) -> None:
        """One output point; `values` follows the columns given to `begin`."""


@dataclass
class Outcome:
    status: str
    t_end: float                   # last consistent communication point (the last row written), or
                                   # the time an instance returned early at (`early_return_time`)
    message: str = ""
    macro_steps: int = 0           # steps completed
    constants: Dict[str, float] = field(default_factory=dict)
    warnings: List[str] = field(default_factory=list)
    step_control: Optional[Dict[str, object]] = None   # statistics of a step-controlled run
    iteration: Optional[Dict[str, object]] = None      # statistics of the implicit master's iteration


class StopRequest:
    """Asks the loop to stop at the end of the current step (set on Ctrl-C by `on_sigint`)."""

    def __init__(self):
        self.requested = False

    @contextmanager
    def on_sigint(self) -> Iterator["StopRequest"]:
        """While active, a first Ctrl-C sets `requested`, a second one raises KeyboardInterrupt.

        Signal handlers can only be installed in the main thread; elsewhere Ctrl-C keeps its
        default behaviour and the loop handles the KeyboardInterrupt itself.
        """
        if threading.current_thread() is not threading.main_thread():
            yield self
            return

        def handler(signum, frame):
            self.requested = True
            signal.signal(signal.SIGINT, previous)

        previous = signal.signal(signal.SIGINT, handler)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, previous)


def communication_grid(start: float, stop: float, step: float,
                       output_interval: Optional[float]) -> Tuple[int, int]:
    """Number of steps and the output decimation (a row every `every` steps).

    The stop time must be a whole number of steps after the start; an explicit output interval
    a whole number of steps. Without one, rows are written every `step` (every step).
    """
    if not (math.isfinite(step) and step > 0):
        raise ConfigurationError(f"the step must be a positive number, not {step}")
    if not (math.isfinite(stop) and stop > start):
        raise ConfigurationError(f"the stop time must be after the start time {start}, not {stop}")
    n_steps = round((stop - start) / step)
    if abs(n_steps * step - (stop - start)) > GRID_RTOL * (stop - start):
        raise ConfigurationError(f"the stop time {stop} is not a whole number of steps of {step}")
    if output_interval is None:
        return n_steps, 1
    every = round(output_interval / step)
    if every < 1 or abs(every * step - output_interval) > GRID_RTOL * output_interval:
        raise ConfigurationError(f"the output interval {output_interval} is not a whole number of "
                                 f"steps of {step}")
    return n_steps, every


def time_label(t: float) -> float:
    """The communication point as written: t rounded to 12 significant digits (0.3, not 0.30000000000000004)."""
    return float(f"{t:.12g}")


class Port:
    """One instance's buffers and bound fmpy functions for the step loop.

    The attributes are the arguments of the bare fmpy calls (`flexarm bench` times them alone):
    ``set_real(component, in_vr, n_in, in_buf)`` after ``in_buf[i] = row[j] for i, j in feeds``
    (`row` is the system's output row), ``do_step(component, t, h, fmi2True)`` and
    ``get_real(component, out_vr, n_out, out_view)``, `out_view` being the instance's slice of `row`.
    ``push`` sets all inputs, ``push_upstream`` those whose sources are in `upstream` (the row
    positions of the instances before this one in the visiting order), ``push_late`` the others.
    The instance's outputs are the row positions ``offset .. offset + n_out - 1``.
    rolls_back: the master may set an earlier FMU state, so doStep is told not to discard them.
    """

    def __init__(self, unit: FmuUnit, plan_unit, row, upstream: AbstractSet[int], rolls_back: bool = False):
        self.component, self.set_real, self.get_real, self.do_step = unit.io_functions()
        self.unit, self.row = unit, row
        inputs = [(v.valueReference, source) for v, source in plan_unit.inputs]
        n_out = len(plan_unit.outputs)
        self.n_in, self.n_out = len(inputs), n_out
        self.in_vr, self.in_buf, self.feeds, self.push = self._setter(inputs)
        self.offset = plan_unit.offset
        self.push_upstream = self._setter([(vr, j) for vr, j in inputs if j in upstream])[3]
        self.push_late = self._setter([(vr, j) for vr, j in inputs if j not in upstream])[3]
        self.out_vr = (ctypes.c_uint * n_out)(*[v.valueReference for v in plan_unit.outputs])
        self.out_view = (ctypes.c_double * n_out).from_buffer(row, plan_unit.offset * ctypes.sizeof(ctypes.c_double))
        comp, get_real, do_step, out_vr, out_view = self.component, self.get_real, self.do_step, self.out_vr, self.out_view

        def fetch():
            get_real(comp, out_vr, n_out, out_view)

        no_earlier_state = fmi2False if rolls_back else fmi2True   # noSetFMUStatePriorToCurrentPoint
        self.no_earlier_state = no_earlier_state

        def step(t, h):
            do_step(comp, t, h, no_earlier_state)

        self.fetch = fetch if n_out else _nothing
        self.step = step

    def _setter(self, inputs: Sequence[Tuple[int, int]]):
        """(value references, buffer, feeds, function) setting `inputs`, (value reference, row
        position) pairs, from the row with one fmi2SetReal; the function does nothing without inputs."""
        comp, set_real, row, n = self.component, self.set_real, self.row, len(inputs)
        vr = (ctypes.c_uint * n)(*[r for r, _ in inputs])
        buf = (ctypes.c_double * n)()
        feeds = tuple(enumerate(j for _, j in inputs))

        def push():
            for i, j in feeds:
                buf[i] = row[j]
            set_real(comp, vr, n, buf)

        return vr, buf, feeds, (push if n else _nothing)


def _nothing() -> None:
    """Stands for a call an instance without inputs (or outputs) skips."""


def make_ports(plan: SystemPlan, units: Sequence[FmuUnit], row, rolls_back: bool = False) -> List[Port]:
    """The ports of the instances of `plan` in its visiting order, sharing the output row `row`."""
    ports: List[Port] = []
    upstream: Set[int] = set()
    for i in plan.order:
        plan_unit = plan.units[i]
        ports.append(Port(units[i], plan_unit, row, frozenset(upstream), rolls_back))
        upstream.update(range(plan_unit.offset, plan_unit.offset + len(plan_unit.outputs)))
    return ports


class StepFault(Exception):
    """An FMI call of `port` raised `error` (a status above fmi2Warning) during a macro step."""

    def __init__(self, port: Port, error: FMICallException):
        super().__init__(str(error))
        self.port, self.error = port, error


def macro_step(ports: Sequence[Port], gauss_seidel: bool) -> Callable[[float, float], None]:
    """The function advancing every instance from t to t + h and resolving t + h in the output row
    (see the module docstring); an FMI call above fmi2Warning raises `StepFault`."""
    def gauss_seidel_step(t: float, h: float) -> None:
        for port in ports:
            try:
                port.push()
                port.step(t, h)
                port.fetch()
            except FMICallException as e:
                raise StepFault(port, e) from None

    def jacobi_step(t: float, h: float) -> None:
        for port in ports:
            try:
                port.step(t, h)
            except FMICallException as e:
                raise StepFault(port, e) from None
        resolve(ports)

    return gauss_seidel_step if gauss_seidel else jacobi_step


def resolve(ports: Sequence[Port]) -> None:
    """Resolve a communication point (module docstring): in order, set the inputs fed from earlier
    instances and get the outputs of every instance; then set the remaining inputs."""
    for port in ports:
        try:
            port.push_upstream()
            port.fetch()
        except FMICallException as e:
            raise StepFault(port, e) from None
    for port in ports:
        try:
            port.push_late()
        except FMICallException as e:
            raise StepFault(port, e) from None


def step_failure(fault: StepFault, row, columns: Sequence[str], t: float, t_next: float,
                 gauss_seidel: bool) -> Tuple[str, str]:
    """(status, message) of a run ended by `fault` in the step from t to t_next.

    A non-finite output that reached an instance's inputs is refused there with fmi2Error; the
    run diverged at the output, not failed at the instance that refused it.
    """
    function, status, unit = fault.error.function, fault.error.status, fault.port.unit
    if isinstance(fault.error, EarlyReturned):
        reason = unit.log[-1][1] if unit.log else "the FMU logged nothing"   # the early return's own message
        return DIVERGED, f"{unit.name}: {fault.error}; FMU log: {reason}"
    if not math.isfinite(sum(row)):
        return DIVERGED, (f"{non_finite_message(row, columns, t_next)} ({unit.name} refused it: "
                          f"{unit.api}{status_name(status).capitalize()} from {function})")
    at_start = function.endswith("DoStep") or (gauss_seidel and function in ("fmi2SetReal", "fmi3SetFloat64"))
    error = unit.fault(function, status, time_label(t if at_start else t_next))
    return (DIVERGED if status == fmi2Discard else FAILED), str(error)


def early_return_time(fault: StepFault) -> Optional[float]:
    """The time an instance returned early at, if that is what `fault` is (the run's end time)."""
    return fault.error.time if isinstance(fault.error, EarlyReturned) else None


class StepEnded(Exception):
    """A communication step ended the run: `status` (DIVERGED or FAILED) and the message saying why,
    for a caller that takes the steps one by one (`begin_point`, `checked_step`); `time`: the time
    an instance returned early at, if one did."""

    def __init__(self, status: str, message: str, time: Optional[float] = None):
        super().__init__(message)
        self.status, self.message, self.time = status, message, time


def begin_point(ports: Sequence[Port], row, columns: Sequence[str], t0: float) -> None:
    """Resolve the start point t0 in the row; StepEnded if a call fails or an output is not finite."""
    try:
        resolve(ports)
    except StepFault as fault:
        raise StepEnded(*step_failure(fault, row, columns, t0, t0, False)) from None
    if not math.isfinite(sum(row)):
        raise StepEnded(DIVERGED, non_finite_message(row, columns, t0))


def checked_step(ports: Sequence[Port], row, columns: Sequence[str],
                 gauss_seidel: bool) -> Callable[[float, float, float], None]:
    """`macro_step` for a caller that takes the steps one by one: ``step(t, h, t_next)`` raises
    StepEnded when the step fails or leaves an output non-finite (the run's end, as in `_run`)."""
    advance = macro_step(ports, gauss_seidel)

    def step(t: float, h: float, t_next: float) -> None:
        try:
            advance(t, h)
        except StepFault as fault:
            raise StepEnded(*step_failure(fault, row, columns, t, t_next, gauss_seidel),
                            early_return_time(fault)) from None
        if not math.isfinite(sum(row)):
            raise StepEnded(DIVERGED, non_finite_message(row, columns, t_next))
    return step


class StepLoop(Protocol):
    """A way of stepping the system other than the fixed-step loop (`step_control.StepControl`)."""

    @property
    def rolls_back(self) -> bool:
        """Whether it calls fmi2SetFMUstate to go back to an earlier time."""

    def check(self, plan: SystemPlan) -> None:
        """Raise ConfigurationError if the loop cannot run `plan`."""

    def run(self, ports: List[Port], row, columns: Sequence[str], t0: float, h: float, n_steps: int,
            every: int, gauss_seidel: bool, sink: RowSink, progress, stop: StopRequest) -> Outcome:
        """Like the fixed-step loop: the same grid, `h` being the nominal step."""


def simulate(plan: SystemPlan, *, master: str, stop_time: float, step: float,
             output_interval: Optional[float], sink: RowSink, progress, stop: StopRequest,
             loop: Optional[StepLoop] = None, early_return: bool = True) -> Outcome:
    """Instantiate, initialize and step the system of `plan`, writing rows to `sink`.

    loop: None for the fixed-step loop of this module. early_return: FMI 3.0 instances are allowed
    to return early from fmi3DoStep (the run then ends at the time they return at).
    Raises ConfigurationError for anything that goes wrong before the first step (loading,
    start values the FMUs reject, initialization); everything later is reported in the Outcome.
    """
    if master not in MASTERS:
        raise ConfigurationError(f"unknown master algorithm '{master}' (choose from {', '.join(MASTERS)})")
    n_steps, every = communication_grid(plan.start_time, stop_time, step, output_interval)
    if loop is not None:
        loop.check(plan)
    run = _run if loop is None else loop.run
    units = [make_unit(u.name, u.path, u.description, early_return) for u in plan.units]
    try:
        constants = set_up(plan, units, stop_time)
        sink.begin(plan.columns, constants)
        row = (ctypes.c_double * len(plan.columns))()
        rolls_back = loop is not None and loop.rolls_back
        ports = make_ports(plan, units, row, rolls_back)
        outcome = run(ports, row, plan.columns, plan.start_time, step, n_steps, every,
                      master == "gauss-seidel", sink, progress, stop)
        outcome.constants = constants
    finally:
        problems = [p for unit in units for p in unit.close()]
    # a warning an FMU logs again after its state was set back (rollback) is listed once
    outcome.warnings = list(dict.fromkeys([w for unit in units for w in unit.warnings()] + outcome.warnings + problems))
    return outcome


def set_up(plan: SystemPlan, units: List[FmuUnit], stop_time: Optional[float]) -> Dict[str, float]:
    """Instantiate every unit, apply its start values, initialize (stop_time None: none); return the
    inquired values.

    Raises ConfigurationError naming the unit and the call that failed; the caller closes the units.
    """
    for unit, plan_unit in zip(units, plan.units):
        try:
            unit.instantiate()
        except Exception as e:  # fmpy raises plain exceptions for a missing binary or a failed instantiate
            raise ConfigurationError(f"cannot load {unit.path} (instance '{unit.name}'): {e}") from None
        try:
            unit.set_values(plan_unit.values)
        except FmuCallError as e:
            raise ConfigurationError(f"{unit.name} rejected a start value: {e}") from None
    for unit in units:
        try:
            unit.initialize(plan.start_time, stop_time)
        except FmuCallError as e:
            raise ConfigurationError(f"{unit.name} failed to initialize: {e}") from None
    return {name: units[i].read_real(variable) for name, i, variable in plan.inquire}


def _run(ports: List[Port], row, columns: Sequence[str], t0: float, h: float, n_steps: int,
         every: int, gauss_seidel: bool, sink: RowSink, progress, stop: StopRequest) -> Outcome:
    """The fixed-step loop."""
    nbytes = ctypes.sizeof(row)
    prev = (ctypes.c_double * len(row))()
    isfinite, memmove = math.isfinite, ctypes.memmove
    write = sink.row
    advance = macro_step(ports, gauss_seidel)
    t = t_next = t0
    k = written = 0

    def ended(status: str, message: str, reached: Optional[float] = None) -> Outcome:
        """End during step k: t_k is the last consistent point; write its row (kept in `prev`) if needed.
        reached: the time an instance returned early at, the run's end."""
        if written < k:
            write(time_label(t0 + k * h), prev)
        return Outcome(status, time_label(t0 + k * h if reached is None else reached), message, k)

    try:
        resolve(ports)
        if not isfinite(sum(row)):
            return Outcome(DIVERGED, time_label(t0), non_finite_message(row, columns, t0), 0)
        write(time_label(t0), row)
        native = GaussSeidelSteps.for_ports(ports, row, prev) if gauss_seidel else None
        if native is not None:
            # The same steps in C, from one output row to the next (a stop request is seen there).
            while k < n_steps:
                done, reason, failed = native.run(t0, h, k, min(every - k % every, n_steps - k))
                k += done
                t, t_next = t0 + k * h, t0 + (k + 1) * h
                if failed is not None:
                    raise StepFault(ports[failed[0]], failed[1])
                if reason == NOT_FINITE:
                    return ended(DIVERGED, non_finite_message(row, columns, t_next))
                write(time_label(t), row)
                written = k
                progress.update(t)
                if stop.requested and k < n_steps:
                    return Outcome(INTERRUPTED, time_label(t), f"interrupted by the user at t={time_label(t)} s", k)
            return Outcome(COMPLETED, time_label(t0 + n_steps * h), "", n_steps)
        for k in range(n_steps):
            t = t0 + k * h
            t_next = t0 + (k + 1) * h
            memmove(prev, row, nbytes)
            advance(t, h)
            if not isfinite(sum(row)):
                return ended(DIVERGED, non_finite_message(row, columns, t_next))
            if (k + 1) % every == 0 or k + 1 == n_steps or stop.requested:
                write(time_label(t_next), row)
                written = k + 1
                progress.update(t_next)
                if stop.requested:
                    return Outcome(INTERRUPTED, time_label(t_next),
                                   f"interrupted by the user at t={time_label(t_next)} s", k + 1)
        return Outcome(COMPLETED, time_label(t0 + n_steps * h), "", n_steps)
    except StepFault as fault:
        return ended(*step_failure(fault, row, columns, t, t_next, gauss_seidel), early_return_time(fault))
    except KeyboardInterrupt:
        # no handler installed (not the main thread): the rows already written are what is kept
        return Outcome(INTERRUPTED, time_label(t0 + written * h), "interrupted by the user", written)
    finally:
        progress.close()


def non_finite_message(row, columns: Sequence[str], t: float) -> str:
    """Which outputs of the row became non-finite at t (the first few)."""
    bad = [c for c, v in zip(columns, row) if not math.isfinite(v)]
    what = ", ".join(bad[:5]) if bad else "the outputs (sum overflows)"
    return f"{what} became non-finite at t={time_label(t)} s"
