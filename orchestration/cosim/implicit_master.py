"""The implicit master (``--master implicit``): in each communication step, the inputs held over the
step are the ones consistent with the step's end, found by iterating on the interface with FMU
state rollback.

The explicit masters (`master`) hold a torn input (`torn_inputs`; the plant's torque in the paper's
loop) at its source's value from the step's start: explicit Euler on the loop, unstable once the
step exceeds 2 / |lambda| of the loop's fastest eigenvalue, and a chatter of amplitude proportional
to the step at a switching feedthrough. Here, with U the values of the outputs feeding torn inputs
and G(U) those outputs at the step's end when U is held over the step, every step solves
U = G(U) (`interface_solver`), an implicit (backward Euler) coupling:

1. the looped instances' states are saved (fmi2GetFMUstate) and U is predicted from the previous
   steps (`interface_solver.Predictor`);
2. the first sweep: the instances are visited in the plan's order as by the Gauss-Seidel master
   (set the inputs, fmi2DoStep, get the outputs) with the torn inputs set to U, except the
   trailing followers (the controller), whose inputs are set without a step: until U is settled
   they answer with their state from the step's start, their outputs corrected by their drift
   over a step (the change of their outputs at fixed inputs that stepping them made, measured when
   they step: against their answer at the same inputs, or against the model's fixed point);
3. the master's model of the step around the last sweep (the base): the holders' outputs read by
   others are affine in U, Y(U) = Y_b + S (U - U_b), with the step sensitivities S by forward
   differences over the step (the sensed instances set back with fmi2SetFMUstate and stepped with
   one component of U moved), kept from step to step; the followers are evaluated exactly through
   their direct feedthrough at Y(U) (set inputs, get outputs, no step). `InterfaceSolver.solve`
   finds the consistent U of that model with Newton's method, and with Filippov's value where a
   follower's output jumps (Kp sgn(e));
4. if that U lies within the tolerance of U_b and the trailing followers have stepped, the base
   is the step's result. If they have not, they step now (the model becomes exact at the base) and
   the model is solved again. Otherwise the sensed instances are set back (fmi2SetFMUstate), step
   with the new U, the trailing followers step (set back first if they had stepped), and the model
   is solved again from that sweep. S is refreshed (before the next solve) at the first step and
   when the correction shrinks by less than `SLOW_ITERATION` from one sweep to the next or a step
   needs more than `SWEEPS_BEFORE_REFRESH` sweeps; after `MAX_SWEEPS` the step is accepted as it
   is and counted as unconverged (in the statistics and as a warning).

Only the plan's connections and visiting order, the declared direct feedthrough (through that
order) and FMI calls are used: nothing of the models is known. Every looped instance must declare
canGetAndSetFMUstate; `ImplicitCoupling.check` refuses a system where one does not.

What the row holds at a communication point: every output as its FMU returned it after the
accepted sweep, except the outputs feeding torn inputs, which hold U, the value the holders held
over the step (equal to the FMU's output within the tolerance, or, at a jump, the convexified
value between the two sides, which the FMU's own output is not).

Ends of a run as with the other masters (`master`): ``diverged`` when a sweep's instance returns
fmi2Discard or an output becomes non-finite (the rows up to the last consistent point are kept),
``failed`` on fmi2Error or fmi2Fatal, also from fmi2GetFMUstate / fmi2SetFMUstate,
``interrupted`` at the end of the step after a stop request. Costs per communication step (the
statistics in `Outcome.iteration`): holder steps (sweeps and finite-difference sweeps), follower
steps, follower evaluations (the model's; each sets the follower's inputs that depend on U and
gets the outputs the interface needs), and per step one state save of each looped instance and a
state restore per instance stepped again.

Where every instance is FMI 2.0 and a C compiler is there, the steps run in C (`implicit_native`:
the same arithmetic in the same order, from one output row to the next, a stop request seen at the
next row); this module's Python steps are the fallback and the contract, and give the same numbers.
An FMI 3.0 instance allowed to return early ends the run as ``diverged`` at the time it returned at.
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple

import numpy as np
from fmpy.fmi1 import FMICallException

from ..errors import COMPLETED, DIVERGED, FAILED, INTERRUPTED, ConfigurationError
from .fmu_unit import FmuCallError
from .implicit_native import MODEL_NOT_FINITE, ROW_NOT_FINITE, S_NOT_FINITE, Failure, ImplicitSteps
from .interface_solver import InterfaceSolver, Predictor, matvec
from .master import (
    Outcome,
    Port,
    RowSink,
    StepEnded,
    StepFault,
    StopRequest,
    begin_point,
    early_return_time,
    non_finite_message,
    step_failure,
    time_label,
)
from .system import SystemPlan
from .torn_inputs import plan_wiring, torn_inputs

IMPLICIT = "implicit"
DEFAULT_RTOL = 1e-3
DEFAULT_ATOL = 1e-3
#: Forward-difference increment of the step sensitivities, relative to max(|U_j|, nominal_j).
SENSITIVITY_INCREMENT = 1e-3
#: A correction that shrinks by less than this factor from one sweep to the next refreshes S.
SLOW_ITERATION = 0.2
#: A step that needs more sweeps than this refreshes S.
SWEEPS_BEFORE_REFRESH = 3
MAX_SWEEPS = 12


@dataclass(frozen=True)
class ImplicitCoupling:
    """The implicit master's settings (tolerances of the interface values, `interface_solver`); a
    `master.StepLoop`."""

    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    rolls_back: ClassVar[bool] = True

    def check(self, plan: SystemPlan) -> None:
        if not all(math.isfinite(x) and x > 0 for x in (self.rtol, self.atol)):
            raise ConfigurationError(f"the implicit master needs tolerances > 0, not rtol {self.rtol}, "
                                     f"atol {self.atol}")
        for i in torn_inputs(plan_wiring(plan)).looped:
            unit = plan.units[plan.order[i]]
            if not unit.description.coSimulation.canGetAndSetFMUstate:
                raise ConfigurationError(
                    f"the implicit master steps {unit.name} ({unit.description.modelName}) again within a "
                    f"communication step, which needs fmi2GetFMUstate and fmi2SetFMUstate, and its FMU does "
                    f"not provide them (canGetAndSetFMUstate is not true); use --master gauss-seidel or jacobi")

    def run(self, ports: List[Port], row, columns: Sequence[str], t0: float, h: float, n_steps: int,
            every: int, gauss_seidel: bool, sink: RowSink, progress, stop: StopRequest) -> Outcome:
        return self.stepwise(ports, row, columns, t0, h).run(n_steps, every, sink, progress, stop)

    def stepwise(self, ports: List[Port], row, columns: Sequence[str], t0: float, h: float) -> "_ImplicitRun":
        """A run to be stepped by its caller (`_ImplicitRun.take_step`), the nominal step `h`."""
        return _ImplicitRun(self, ports, row, columns, t0, h)


class _Diverged(Exception):
    """A sweep or the model gave a non-finite value (the message says which)."""


def _sensitivities_message(columns: Sequence[str], probes: np.ndarray, t: float) -> str:
    return (f"the step sensitivities of {', '.join(columns[j] for j in probes)} "
            f"became non-finite at t={time_label(t)} s")


def _model_message(U: np.ndarray) -> str:
    return f"the interface iteration left the finite numbers (U = {U.tolist()})"


def _nominal(port: Port, position: int) -> float:
    """The nominal value of the output at row `position` of `port`'s instance (1 if not declared)."""
    vr = port.out_vr[position - port.offset]
    variable = next(v for v in port.unit.description.modelVariables
                    if v.valueReference == vr and v.causality == "output" and v.type == "Real")
    return abs(float(variable.nominal)) if variable.nominal not in (None, "", 0) else 1.0


class _Feedthrough:
    """A follower evaluated through its direct feedthrough in the model: sets the inputs whose sources
    depend on U (`sources`, row positions) and gets the outputs the model needs (`targets`), with the
    unit's `bound_real_io` (called many times per step)."""

    def __init__(self, port: Port, sources: Sequence[int], targets: Sequence[int], view: np.ndarray):
        self.port, self.view = port, view
        inputs = [(port.in_vr[i], j) for i, j in port.feeds if j in set(sources)]
        self.sources = np.array([j for _, j in inputs], int)
        self.targets = np.array([j for j in targets if port.offset <= j < port.offset + port.n_out], int)
        self.n_in, self.n_out = len(self.sources), len(self.targets)
        self.in_vr = in_vr = (ctypes.c_uint * self.n_in)(*[vr for vr, _ in inputs])
        self.in_buf = in_buf = (ctypes.c_double * self.n_in)()
        self.in_view = np.ctypeslib.as_array(in_buf) if self.n_in else np.zeros(0)
        self.out_vr = out_vr = (ctypes.c_uint * self.n_out)(*[port.out_vr[j - port.offset] for j in self.targets])
        self.out_buf = out_buf = (ctypes.c_double * self.n_out)()
        self.out_view = np.ctypeslib.as_array(out_buf) if self.n_out else np.zeros(0)
        self.set_real, self.get_real = port.unit.bound_real_io(in_vr, in_buf, out_vr, out_buf)

    def set_inputs(self) -> None:
        if self.n_in:
            self.view.take(self.sources, out=self.in_view)
            try:
                self.set_real()
            except FMICallException as e:
                raise StepFault(self.port, e) from None

    def __call__(self) -> None:
        self.set_inputs()
        if self.n_out:
            try:
                self.get_real()
            except FMICallException as e:
                raise StepFault(self.port, e) from None
            self.view.put(self.targets, self.out_view)


class _ImplicitRun:
    """One run of the implicit master over `ports` (in the plan's visiting order)."""

    def __init__(self, coupling: ImplicitCoupling, ports: List[Port], row, columns: Sequence[str], t0: float,
                 h: float):
        self.coupling, self.ports, self.row, self.columns, self.t0, self.h = coupling, ports, row, columns, t0, h
        self.step_size = h          # of the step being taken
        self.view = np.ctypeslib.as_array(row)
        self.torn = torn = torn_inputs([([j for _, j in p.feeds], range(p.offset, p.offset + p.n_out))
                                        for p in ports])
        owner = {j: i for i, p in enumerate(ports) for j in range(p.offset, p.offset + p.n_out)}
        self.nominal = np.array([_nominal(ports[owner[j]], j) for j in torn.interface])
        self.interface, self.probes = np.array(torn.interface, int), np.array(torn.probes, int)
        varying = set(torn.probes) | {j for j, i in owner.items() if i in torn.followers}
        needed = set(torn.interface) | {j for i in torn.followers for _, j in ports[i].feeds}
        self.feedthrough = [_Feedthrough(ports[i], sorted(varying), sorted(needed), self.view)
                            for i in torn.followers]
        self.first_sweep = [i for i in range(len(ports)) if i not in torn.trailing]
        n = len(torn.interface)
        self.solver = InterfaceSolver(n, coupling.rtol, coupling.atol, self.nominal)
        self.predictor = Predictor(n)
        self.S = np.zeros((len(torn.probes), n))
        self.sensitivities_due = n > 0
        self.stale = False          # the sensed instances are not at the base (after finite differences)
        self.trailed = False        # the trailing followers have stepped in this step
        self.drift = np.zeros(n)    # of the interface outputs owned by trailing followers, over a step
        self.drifting = np.array([owner[j] in torn.trailing for j in torn.interface])
        self.states: Dict[int, object] = {}
        self.nbytes = ctypes.sizeof(row)
        self.prev = (ctypes.c_double * len(row))()        # the row at the step's start
        self.base_row = (ctypes.c_double * len(row))()    # the row after the last sweep
        self.U_b = np.zeros(n)
        self.Y_b = np.zeros(len(torn.probes))
        self.sweeps = self.sensitivity_sweeps = self.follower_steps = self.refreshes = 0
        self.switching_steps = self.unconverged = 0
        self.largest_unconverged = 0.0
        #: the steps in C (`implicit_native`, which reads this run's state), or None: this class's Python steps
        self.native: Optional[ImplicitSteps] = None
        self.native = ImplicitSteps.for_run(self)

    # -- the run -------------------------------------------------------------------------------------
    def run(self, n_steps: int, every: int, sink: RowSink, progress, stop: StopRequest) -> Outcome:
        row, write, t0, h = self.row, sink.row, self.t0, self.h
        t = t_next = t0
        k = written = 0

        def ended(status: str, message: str, reached: Optional[float]) -> Outcome:
            """End during step k: t_k is the last consistent point; write its row (kept in `prev`) if needed.
            reached: the time an instance returned early at, the run's end."""
            if written < k:
                write(time_label(t0 + k * h), self.prev)
            return self._outcome(status, t0 + k * h if reached is None else reached, message, k)

        try:
            begin_point(self.ports, row, self.columns, t0)
            write(time_label(t0), row)
            if self.native is not None:
                # the same steps in C, from one output row to the next (a stop request is seen there)
                while k < n_steps:
                    done, failure = self.native.run(t0, h, k, min(every - k % every, n_steps - k))
                    k += done
                    if failure is not None:
                        raise StepEnded(*self._native_end(failure, t0 + k * h, t0 + (k + 1) * h))
                    write(time_label(t0 + k * h), row)
                    written = k
                    progress.update(t0 + k * h)
                    if stop.requested and k < n_steps:
                        return self._outcome(INTERRUPTED, t0 + k * h,
                                             f"interrupted by the user at t={time_label(t0 + k * h)} s", k)
                return self._outcome(COMPLETED, t0 + n_steps * h, "", n_steps)
            for k in range(n_steps):
                t, t_next = t0 + k * h, t0 + (k + 1) * h
                ctypes.memmove(self.prev, row, self.nbytes)
                self.take_step(t, h, t_next)
                if (k + 1) % every == 0 or k + 1 == n_steps or stop.requested:
                    write(time_label(t_next), row)
                    written = k + 1
                    progress.update(t_next)
                    if stop.requested:
                        return self._outcome(INTERRUPTED, t_next,
                                             f"interrupted by the user at t={time_label(t_next)} s", k + 1)
            return self._outcome(COMPLETED, t0 + n_steps * h, "", n_steps)
        except StepEnded as end:
            return ended(end.status, end.message, end.time)
        except KeyboardInterrupt:           # no handler installed (not the main thread)
            return self._outcome(INTERRUPTED, t0 + written * h, "interrupted by the user", written)
        finally:
            progress.close()

    def take_step(self, t: float, h: float, t_next: float) -> None:
        """One communication step from t by h (to t_next); StepEnded when it ends the run."""
        if self.native is not None:
            failure = self.native.take_step(t, h)
            if failure is not None:
                raise StepEnded(*self._native_end(failure, t, t_next))
            return
        try:
            self._step(t, h, t_next)
        except _Diverged as diverged:
            raise StepEnded(DIVERGED, str(diverged)) from None
        except StepFault as fault:
            raise StepEnded(*step_failure(fault, self.row, self.columns, t, t_next, True),
                            early_return_time(fault)) from None
        except FmuCallError as error:       # saving or restoring a state failed
            raise StepEnded(FAILED, str(error)) from None

    def _native_end(self, failure: Failure, t: float, t_next: float) -> Tuple[str, str]:
        """(status, message) of the C step from t to t_next ended by `failure`: those of `take_step`."""
        if failure.reason == ROW_NOT_FINITE:
            return DIVERGED, non_finite_message(self.row, self.columns, t_next)
        if failure.reason == S_NOT_FINITE:
            return DIVERGED, _sensitivities_message(self.columns, self.probes, t)
        if failure.reason == MODEL_NOT_FINITE:
            return DIVERGED, _model_message(failure.bad_U)
        port = self.ports[failure.port]
        if failure.function in ("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate"):
            time = None if failure.function == "fmi2FreeFMUstate" else t
            return FAILED, str(port.unit.fault(failure.function, failure.status, time))
        fault = StepFault(port, FMICallException(failure.function, failure.status))
        return step_failure(fault, self.row, self.columns, t, t_next, True)

    def _step(self, t: float, h: float, t_next: float) -> None:
        """Advance every instance from t by h to t_next with consistent interface values (module docstring)."""
        torn, solver = self.torn, self.solver
        self.step_size = h
        self.states = {i: self.ports[i].unit.save_state(t) for i in torn.looped}
        try:
            U, predicted_widths = self.predictor.predict(self.view[self.interface])
            widths: Optional[np.ndarray] = predicted_widths
            self._sweep(U, self.first_sweep, t, restore=False)
            self.sweeps += 1
            self._set_trailing_inputs()
            self.trailed = not torn.trailing
            sweeps, previous = 1, None
            while True:
                self._take_base(U, t_next)
                if self.sensitivities_due:
                    self._sensitivities(t)
                found = solver.solve(self._evaluate, U, self._interface_values(), widths)
                correction = float(np.max(np.abs(found - U) / solver.tolerance(U), initial=0.0))
                widths = None
                if correction <= 1.0 and self.trailed:
                    break
                if correction <= 1.0:
                    ctypes.memmove(self.row, self.base_row, self.nbytes)
                    self._step_trailing(U, t, before=self.view[self.interface].copy())
                    continue
                if sweeps >= MAX_SWEEPS:
                    self.unconverged += 1
                    self.largest_unconverged = max(self.largest_unconverged, correction)
                    break
                self.sensitivities_due = sweeps >= SWEEPS_BEFORE_REFRESH or (
                    previous is not None and correction > SLOW_ITERATION * previous)
                U, previous = found, correction
                self._sweep(U, torn.sensed, t, restore=True)
                self.stale = False
                self.sweeps += 1
                sweeps += 1
                # U is the model's fixed point: where the trailing followers had not stepped, their
                # outputs there were U less the drift (within the solve's goal)
                self._step_trailing(U, t, before=None if self.trailed else U - self.drift)
            self._settle(U, found, t)
        finally:
            for i, state in self.states.items():
                self.ports[i].unit.free_state(state)
            self.states = {}

    # -- sweeps and the model ------------------------------------------------------------------------
    def _sweep(self, U: np.ndarray, indices: Sequence[int], t: float, restore: bool) -> None:
        """Step the instances `indices` in order from t (set back to t first when `restore`), the
        torn inputs set to U, the others to their sources' outputs at the step's end."""
        self.view[self.interface] = U
        for i in indices:
            port = self.ports[i]
            if restore:
                port.unit.restore_state(self.states[i], t)
            try:
                port.push()
                port.step(t, self.step_size)
                port.fetch()
            except FMICallException as e:
                raise StepFault(port, e) from None

    def _set_trailing_inputs(self) -> None:
        """Before they step, the trailing followers answer with their state at the step's start."""
        for i in self.torn.trailing:
            port = self.ports[i]
            try:
                port.push()
                port.fetch()
            except FMICallException as e:
                raise StepFault(port, e) from None

    def _step_trailing(self, U: np.ndarray, t: float, before: Optional[np.ndarray] = None) -> None:
        """Step the trailing followers from t with their inputs from the row, U held (set back first
        if they had stepped in this step). before: their interface outputs at the same inputs with
        their state from the step's start, if known: the drift is measured from it."""
        self._sweep(U, self.torn.trailing, t, restore=self.trailed)
        if before is not None:
            smooth = self.drifting & ~self.solver.switching
            self.drift = np.where(smooth, self.view[self.interface] - before, 0.0)
        self.follower_steps += len(self.torn.trailing)
        self.trailed = True

    def _interface_values(self) -> np.ndarray:
        """The interface outputs in the row, corrected by the drift while the trailing followers
        have not stepped."""
        values = self.view.take(self.interface)
        return values if self.trailed else values + self.drift

    def _take_base(self, U: np.ndarray, t_next: float) -> None:
        """The sweep just made, with U held, is the base of the model."""
        if not math.isfinite(sum(self.view.tolist())):
            raise _Diverged(non_finite_message(self.row, self.columns, t_next))
        self.U_b = U.copy()
        self.Y_b = self.view[self.probes].copy()
        ctypes.memmove(self.base_row, self.row, self.nbytes)

    def _sensitivities(self, t: float) -> None:
        """S by forward differences: per component of U, the sensed instances set back and stepped
        with that component moved; the row is the base's again afterwards."""
        for j in range(len(self.interface)):
            increment = SENSITIVITY_INCREMENT * max(abs(self.U_b[j]), self.nominal[j])
            moved = self.U_b.copy()
            moved[j] += increment
            self._sweep(moved, self.torn.sensed, t, restore=True)
            self.sensitivity_sweeps += 1
            self.S[:, j] = (self.view[self.probes] - self.Y_b) / increment
        ctypes.memmove(self.row, self.base_row, self.nbytes)
        if not np.all(np.isfinite(self.S)):
            raise _Diverged(_sensitivities_message(self.columns, self.probes, t))
        self.stale, self.sensitivities_due = True, False
        self.refreshes += 1
        self.solver.forget_jacobian()

    def _evaluate(self, U: np.ndarray) -> np.ndarray:
        """G(U) of the model: the probes at Y_b + S (U - U_b), the followers through their feedthrough."""
        Y = self.Y_b + matvec(self.S, U - self.U_b)
        if not all(map(math.isfinite, Y.tolist())):
            raise _Diverged(_model_message(U))
        self.view.put(self.probes, Y)
        for evaluate in self.feedthrough:
            evaluate()
        return self._interface_values()

    def _settle(self, U: np.ndarray, consistent: np.ndarray, t: float) -> None:
        """Make the base the communication point: the sensed instances stepped with U again if finite
        differences moved them, the row and the followers' inputs the base's, the interface columns U.
        The predictor is given `consistent`, the model's consistent values at the base (within the
        tolerance of U): what the loop asked for, free of where within the tolerance U happened to be."""
        if self.stale:
            self._sweep(U, self.torn.sensed, t, restore=True)
            self.sensitivity_sweeps += 1
            self.stale = False
        ctypes.memmove(self.row, self.base_row, self.nbytes)
        for evaluate in self.feedthrough:
            evaluate.set_inputs()
        self.view[self.interface] = U
        self.predictor.accept(consistent)
        self.switching_steps += bool(self.solver.switching.any())

    # -- state between steps ---------------------------------------------------------------------------
    def state(self) -> Dict[str, np.ndarray]:
        """What the next step depends on besides the FMUs' states and the row, as named float64
        arrays: the step sensitivities and whether they are due, the followers' drift, the solver's
        and the predictor's state and the statistics. With `restore`, a caller that sets the FMUs
        back to an earlier step (a closed-loop FMU's host) steps on exactly as from there."""
        if self.native is not None:
            return self.native.state()
        counts = [self.sweeps, self.sensitivity_sweeps, self.follower_steps, self.refreshes,
                  self.switching_steps, self.unconverged, self.largest_unconverged, self.sensitivities_due]
        return {"S": self.S.copy(), "drift": self.drift.copy(), "counts": np.array(counts, float),
                **{f"solver.{k}": v for k, v in self.solver.state().items()},
                **{f"predictor.{k}": v for k, v in self.predictor.state().items()}}

    def restore(self, state: Dict[str, np.ndarray]) -> None:
        """Set back a `state` of this run (between two steps)."""
        self._restore_python(state)
        if self.native is not None:
            self.native.load(state)

    def _restore_python(self, state: Dict[str, np.ndarray]) -> None:
        """`restore` of this class's own attributes (those the Python steps use)."""
        self.S, self.drift = state["S"].copy(), state["drift"].copy()
        *counts, self.largest_unconverged, due = state["counts"].tolist()
        (self.sweeps, self.sensitivity_sweeps, self.follower_steps, self.refreshes, self.switching_steps,
         self.unconverged) = (int(x) for x in counts)
        self.sensitivities_due = bool(due)
        for prefix, part in (("solver.", self.solver), ("predictor.", self.predictor)):
            part.restore({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})

    # -- statistics ----------------------------------------------------------------------------------
    def _outcome(self, status: str, t_end: float, message: str, steps: int) -> Outcome:
        if self.native is not None:     # the statistics are read from the C steps' state
            self._restore_python(self.native.state())
        outcome = Outcome(status, time_label(t_end), message, steps, iteration=self._statistics(steps))
        if self.unconverged:
            outcome.warnings.append(f"implicit master: {self.unconverged} step(s) accepted without converging "
                                    f"(largest remaining correction {self.largest_unconverged:.3g} tolerances)")
        return outcome

    def _statistics(self, steps: int) -> Dict[str, object]:
        def per_step(count: int):
            return count / steps if steps else None

        names = [self.ports[i].unit.name for i in range(len(self.ports))]
        return {"rtol": self.coupling.rtol, "atol": self.coupling.atol,
                "iterated": [self.columns[j] for j in self.interface],
                "holders": [names[i] for i in self.torn.holders], "followers": [names[i] for i in self.torn.followers],
                "sweeps": self.sweeps, "sensitivity_sweeps": self.sensitivity_sweeps,
                "sensitivity_refreshes": self.refreshes, "evaluations": self.solver.evaluations,
                "jacobian_refreshes": self.solver.jacobians, "switching_steps": self.switching_steps,
                "unconverged_steps": self.unconverged,
                "holder_steps_per_step": per_step(self.sweeps + self.sensitivity_sweeps),
                "follower_steps_per_step": per_step(self.follower_steps),
                "evaluations_per_step": per_step(self.solver.evaluations)}
