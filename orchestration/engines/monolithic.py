"""Monolithic engine: the loop of Fig. 1 integrated as one ODE, the reference for the co-simulation.

``simulate`` has the engine signature of `runner` (``--engine monolithic``): the same scenario,
parameter values, CSV columns and statuses as the co-simulation, computed without FMI and without
sample-and-hold, by an ODE solver on the closed-loop ODE of `closed_loop.ClosedLoop`.

Integrator. With a smooth law (Lewis's, or a boundary layer phi > 0) the loop is stiff: the arm's
light coordinate (smallest eigenvalue of M about 1e-4 kg m^2) against the joint stiffness and
damping, and for Lewis's law the gain Kv + Kz (||Z|| + Zm) = 110 N m s / rad, give eigenvalues up
to about 5e5 1/s (`loop_eigenvalue_estimate`), so scipy's implicit ``Radau`` (order 5,
finite-difference Jacobian) is used. With the proposed law's switching term the fastest eigenvalue
is the arm's own (about 2.1e3 1/s in case 1, 6.5e3 1/s in case 2; a sliding constraint adds two
poles at -`SLIDING_OMEGA`), within the stability bound of an explicit method at the step sizes the
chattering start needs anyway, so ``RK45`` (Dormand-Prince 5(4), scipy's algorithm) is used: a
one-step method restarts at an event at no cost, where LSODA (the method used before) rebuilt its
history at each of the thousands of events of the start. Case 1, proposed, alpha = 0, over 20 s:
RK45 takes 15288 steps, LSODA 28969; against RK45 at tolerances a thousand times tighter, RK45's
angles are within 2.3e-6 rad and LSODA's within 2.5e-5 rad (the largest differences are in the
chattering start; after 1 s they are 7e-9 and 1.6e-7 rad). At the trajectory's stop (t_switch) the
rates of y_d jump and the sliding joints leave and re-enter their surfaces in an order that the
drift of the sliding constraints (about 1e-10 rad) decides, so for some seconds after it the
solution can depend on the tolerance by about 1e-4 rad, with either method (case 2 with a payload of
0.025 kg, alpha = 0.5: RK45 and LSODA both within 1.2e-4 rad of the tight solution after t_switch,
within 4e-7 and 1.6e-5 rad before it). Any method of `METHODS` can be chosen.
The integration is split at the trajectory's switch time t_switch (the derivatives of y_d jump
there; the segment before it sees the trajectory's left limit) and restarted at every event of the
switching term.

Compiled loop. With RK45 and the closed-loop library of `native_loop`, the integration between
events (the solver's steps, the event location, the divergence check, the rows and the record of
the chattering amplitude) runs in C (`_CompiledRun`); it is the twin of `_Run._segment` with scipy's
RK45 on the Python closed loop, the fallback without a C compiler. The decisions at an event
(`_Run._switch`) stay in Python. The other methods run scipy's solver on the compiled right-hand
side (one C call per evaluation).

Switching term (proposed law with the paper's sgn, eq. 8). A plain ODE solver cannot integrate
Kp sgn(e): the right-hand side jumps at e_i = 0, and because e is a position the loop chatters
about e_i = 0 with shrinking half periods and amplitudes (with the paper's case 1 and alpha = 0:
joint 2 within milliseconds, at microseconds and below 1e-5 rad; joint 1 in a relay cycle of about
1 ms that tightens over the first second), where a step-size controller stalls. The engine
treats the loop as a Filippov system (see `closed_loop`): it holds the sign between events
e_i = 0, located on the solver's dense output (regula falsi), flips it at each crossing, and when
joint i chatters faster than `CHATTER_INTERVAL` (half period; 5 kHz and more, above the arm's
modes) with an amplitude below `CHATTER_AMPLITUDE`, puts it on its sliding surface with the
equivalent torque until that torque leaves the range of the term. The amplitude of a half-wave is
the largest |e_i| at `PEAK_SAMPLES` points of each solver step in it. A half-wave of amplitude below
`ROUNDING_AMPLITUDE` is no motion: next to a crossing located to `EVENT_RESOLUTION`, e_i = y_d - y is
within the rounding of y_d and y (ulp(1 rad) = 2.2e-16), and where e_i crosses slowly its computed
sign can flip back and forth over a few 1e-15 s; the sign follows, but such a flip is not a crossing
of the chattering (counted as one, it would make any crossing look like chattering). The sliding motion is the
Filippov solution, the limit of the chattering as it shrinks; it differs from the chattering
motion by about the chattering's amplitude in e_i, and averages out its rate and torque
oscillations. A smooth law (Lewis's, or a boundary layer phi > 0) has no events.

Output and statuses. Rows are written on the co-simulation's output grid (dense output). The
run ``diverged`` when the state leaves the plant's sane range (the rule of the plant FMU:
non-finite, or |d_i| / l_i > divergence_ratio; `closed_loop.ClosedLoop.divergence`), checked at
every solver step, or when the solver cannot continue (step size underflow: the plant FMU
reports its own integration failure the same way); the last row is the last sane step, which
lies up to one solver step before the state left the range.
``failed`` is an exception in the model code, ``interrupted`` a stop request.

`loop_eigenvalue_estimate` gives the fastest eigenvalue of the loop linearised at the start,
against which a communication step can be judged (holding the inputs over a step h is
unstable beyond about h = 2 / |lambda_max|).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import List, Mapping, Optional, Tuple

import numpy as np
from scipy.integrate import BDF, LSODA, RK45, Radau

from flexarm.orchestration.cosim.master import Outcome, StopRequest, communication_grid, time_label
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines import native_loop
from flexarm.orchestration.engines.closed_loop import N_JOINTS, ClosedLoop, Mode, configured_slaves
from flexarm.orchestration.engines.scenarios import TRAJECTORY, Scenario
from flexarm.orchestration.engines.zeros import linearise
from flexarm.orchestration.errors import COMPLETED, DIVERGED, FAILED, INTERRUPTED, ResultsWriteError

METHODS = {"RK45": RK45, "LSODA": LSODA, "BDF": BDF, "Radau": Radau}
#: Method for a law with a switching term, and for a smooth law (see the module docstring).
SWITCHING_METHOD, SMOOTH_METHOD = "RK45", "Radau"
#: The method whose integration loop runs in C (`native_loop`) when the library is available.
COMPILED_METHOD = "RK45"
RTOL = 1e-6
ATOL = 1e-8
#: Chattering of joint i about e_i = 0 faster than this half period (s) and smaller than this
#: amplitude (rad) is replaced by the sliding motion (see the module docstring).
CHATTER_INTERVAL = 1e-4
CHATTER_AMPLITUDE = 1e-5
#: A half-wave of e_i smaller than this (rad) is rounding noise at a crossing (see the module docstring).
ROUNDING_AMPLITUDE = 1e-12
#: Events are located to this time resolution (s).
EVENT_RESOLUTION = 1e-14
#: |e_i| is sampled at this many evenly spaced points of each solver step (the last is its end) for the
#: chattering amplitude, so that the amplitude does not depend on how long the solver's steps are.
PEAK_SAMPLES = 8


class _Diverged(Exception):
    """The state left the sane range, or the solver could not continue (the message says which)."""


def simulate(scenario: Scenario, fmus: Mapping[str, Path], sink, progress, stop: StopRequest,
             method: Optional[str] = None, rtol: float = RTOL, atol: float = ATOL, native: bool = True) -> Outcome:
    """Run `scenario` as one ODE and write its rows to `sink` (the engine interface of `runner`).

    The FMU files are read for their model descriptions only (the co-simulation's column list and
    checks of the scenario's values, `system.plan_system`); the dynamics are the plain modules, in
    their compiled twins when available unless `native` is False.
    """
    plan = plan_system(scenario.system(fmus))
    n_steps, every = communication_grid(plan.start_time, scenario.stop_time, scenario.step,
                                        scenario.effective_output_interval())
    slaves = configured_slaves(scenario, plan.start_time)
    loop = ClosedLoop(slaves, native)
    record = loop.recorder(plan.columns)
    constants = {}
    for name, position, variable in plan.inquire:
        slave = slaves[plan.units[position].name]
        constants[name] = float(slave.get_real([slave.value_reference(variable.name)])[0])
    sink.begin(plan.columns, constants)
    grid = [plan.start_time + k * scenario.step for k in range(0, n_steps + 1, every)]
    if n_steps % every:                  # the last point is written also off the output grid
        grid.append(plan.start_time + n_steps * scenario.step)
    method = method or (SWITCHING_METHOD if loop.switching else SMOOTH_METHOD)
    if method == COMPILED_METHOD and loop.compiled is not None:
        run: _Run = _CompiledRun(loop, record, sink, progress, stop, grid, rtol, atol)
    else:
        run = _Run(loop, record, sink, progress, stop, grid, METHODS[method], rtol, atol)
    t_switch = float(slaves[TRAJECTORY].t_switch)
    outcome = run.execute([t_switch] if plan.start_time < t_switch < grid[-1] else [])
    outcome.constants = constants
    return outcome


class _Run:
    """The integration of one scenario: segments between events, rows on the output grid.

    (t, s, mode) is the last consistent point reached: the start, a solver step, an event.
    """

    def __init__(self, loop: ClosedLoop, record, sink, progress, stop: StopRequest, grid: List[float],
                 solver_class, rtol: float, atol: float):
        self.loop, self.record, self.sink, self.progress, self.stop = loop, record, sink, progress, stop
        self.grid, self.solver_class, self.rtol, self.atol = grid, solver_class, rtol, atol
        self.t, self.s, self.mode = grid[0], loop.s0.copy(), loop.initial_mode(grid[0], loop.s0)
        self.next_row = 0                               # index in `grid` of the next row to write
        self.steps = 0
        self.last_crossing = [-math.inf] * N_JOINTS
        self.peak_error = np.full(N_JOINTS, np.inf)    # max |e_i| seen since the last crossing of joint i

    def _write(self, t: float, s: np.ndarray, mode: Mode) -> None:
        """One row; the trajectory columns at t itself, as the trajectory FMU reports them."""
        left_limit, self.loop.left_limit = self.loop.left_limit, None
        self.sink.row(time_label(t), self.record(t, s, mode))
        self.loop.left_limit = left_limit

    def _rows_until(self, t: float, dense) -> None:
        """Rows at the grid times up to t (inclusive) from the dense output of the last step."""
        while self.next_row < len(self.grid) and self.grid[self.next_row] <= t:
            time = self.grid[self.next_row]
            self._write(time, dense(time), self.mode)
            self.next_row += 1
            self.progress.update(time)

    def _end(self, status: str, message: str) -> Outcome:
        """Outcome at the current point, whose row is written if it is off the grid."""
        if self.next_row == 0 or self.grid[self.next_row - 1] < self.t:
            self._write(self.t, self.s, self.mode)
        return Outcome(status, time_label(self.t), message, self.steps)

    def execute(self, breakpoints: List[float]) -> Outcome:
        loop = self.loop
        reason = loop.divergence(self.s)
        if reason:
            return self._end(DIVERGED, f"{reason} at t={time_label(self.t)} s")
        self._rows_until(self.t, lambda _: self.s)
        try:
            for end in breakpoints + [self.grid[-1]]:
                loop.left_limit = end if end < self.grid[-1] else None
                self._segment(end)
                loop.left_limit = None
                if self.stop.requested:
                    return self._end(INTERRUPTED, f"interrupted by the user at t={time_label(self.t)} s")
                self.mode = loop.reconcile(self.t, self.s, self.mode)
        except _Diverged as diverged:
            return self._end(DIVERGED, str(diverged))
        except KeyboardInterrupt:       # no handler installed (not the main thread)
            return self._end(INTERRUPTED, "interrupted by the user")
        except ResultsWriteError:
            raise
        except Exception as error:      # a fault in the model code: reported like an FMU error
            return self._end(FAILED, f"{type(error).__name__}: {error} after t={time_label(self.t)} s")
        return Outcome(COMPLETED, time_label(self.grid[-1]), "", self.steps)

    def _segment(self, end: float) -> None:
        """Integrate up to `end`, restarting the solver at each event (or until a stop request)."""
        loop = self.loop
        while self.t < end and not self.stop.requested:
            mode = self.mode
            solver = self.solver_class(lambda t, s: loop.derivative(t, s, mode), self.t, self.s, end,
                                       rtol=self.rtol, atol=self.atol)
            while solver.status == "running" and not self.stop.requested:
                t_old = solver.t
                message = solver.step()
                if solver.status == "failed":
                    raise _Diverged(f"the integration failed at t={time_label(t_old)} s: {message}")
                self.steps += 1
                dense = solver.dense_output()
                t_new, s_new, event = solver.t, solver.y, None
                if loop.switching:
                    g_new = loop.switching_functions(t_new, s_new, mode)
                    if np.any(g_new < 0.0):
                        t_new, event = self._locate(dense, t_old, t_new, mode, np.flatnonzero(g_new < 0.0))
                        s_new = dense(t_new)
                reason = loop.divergence(s_new)
                if reason:
                    raise _Diverged(f"{reason} at t={time_label(t_new)} s")
                self._rows_until(t_new, dense)
                self.t, self.s = t_new, s_new
                if loop.switching:
                    self._record_peaks(t_old, t_new, s_new, dense)
                if event is not None:
                    self._switch(event)
                    break

    def _record_peaks(self, t_old: float, t_new: float, s_new: np.ndarray, dense) -> None:
        """peak_error: the largest |e_i| since joint i's last crossing, sampled at `PEAK_SAMPLES` points of
        the step that ended at (t_new, s_new)."""
        peaks = [self.peak_error, np.abs(self.loop.errors(t_new, s_new))]
        for k in range(1, PEAK_SAMPLES):
            t = t_old + k * (t_new - t_old) / PEAK_SAMPLES
            peaks.append(np.abs(self.loop.errors(t, dense(t))))
        self.peak_error[:] = np.maximum.reduce(peaks)

    def _locate(self, dense, t_a: float, t_b: float, mode: Mode, candidates) -> Tuple[float, int]:
        """Earliest time in (t_a, t_b] at which a switching function of `mode` becomes negative, and
        its joint: regula falsi (Illinois) on the dense output, returning the bracket end on the
        negative side, so that the new mode holds from the returned time on."""
        best = (t_b, int(candidates[0]))
        for i in candidates:
            def g(time, i=i):
                return self.loop.switching_functions(time, dense(time), mode)[i]
            a, b, ga, gb = t_a, best[0], g(t_a), g(best[0])
            if gb >= 0.0:
                continue
            if ga < 0.0:            # already negative at the start of the step: switch at once
                best = (t_a, int(i))
                continue
            side = 0
            while b - a > EVENT_RESOLUTION * max(1.0, abs(b)):
                c = b - gb * (b - a) / (gb - ga)
                if not a < c < b:
                    c = 0.5 * (a + b)
                gc = g(c)
                if gc < 0.0:
                    b, gb = c, gc
                    if side == -1:
                        ga *= 0.5
                    side = -1
                else:
                    a, ga = c, gc
                    if side == 1:
                        gb *= 0.5
                    side = 1
            best = (b, int(i))
        return best

    def _switch(self, i: int) -> None:
        """The mode (and state) after the event of joint i at the current point."""
        loop, t, s, mode = self.loop, self.t, self.s, self.mode
        if mode.sliding[i]:                      # the equivalent torque left the range: sign held
            self.mode = mode.with_sign(i, loop.switched_sign(t, s, mode, i))
            return
        if self.peak_error[i] < ROUNDING_AMPLITUDE:  # rounding noise next to the last crossing, not a half-wave
            self.mode = mode.with_sign(i, -mode.signs[i])
            return
        interval, self.last_crossing[i] = t - self.last_crossing[i], t
        peak, self.peak_error[i] = self.peak_error[i], 0.0
        if interval < CHATTER_INTERVAL and peak < CHATTER_AMPLITUDE:
            trial = mode.with_sliding(i)
            projected = loop.project_on_surface(t, s, trial)
            if loop.sliding_margins(t, projected, trial)[i] >= 0.0:
                self.s, self.mode = projected, trial
                return
        self.mode = mode.with_sign(i, -mode.signs[i])


class _CompiledRun(_Run):
    """`_Run` with RK45 whose integration between events runs in C (`native_loop.CompiledRun`, the twin of
    `_Run._segment` with scipy's RK45: the same steps, event location, divergence check, rows and
    chattering record); the decisions at an event (`_Run._switch`) and the mode bookkeeping stay here."""

    def __init__(self, loop: ClosedLoop, record, sink, progress, stop: StopRequest, grid: List[float],
                 rtol: float, atol: float):
        super().__init__(loop, record, sink, progress, stop, grid, RK45, rtol, atol)
        assert loop.compiled is not None, "the compiled run needs the closed-loop library"
        self.native = loop.compiled.run(grid, rtol, atol, EVENT_RESOLUTION, self.peak_error, PEAK_SAMPLES)

    def _segment(self, end: float) -> None:
        loop, native = self.loop, self.native
        while self.t < end and not self.stop.requested:
            native.start(self.t, self.s, end, self.next_row)
            while not self.stop.requested:
                status = native.advance(self.mode, loop.left_limit)
                self._take_rows()
                self.t, self.s, self.steps = native.t, native.s.copy(), native.steps
                if status in (native_loop.ROWS_FULL, native_loop.BUDGET):
                    continue
                if status == native_loop.FAILED:
                    raise _Diverged(f"the integration failed at t={time_label(self.t)} s: the step size fell "
                                    f"below the spacing of the floating-point numbers")
                if status == native_loop.DIVERGED:
                    reason = loop.divergence(native.trial) or "the state left the plant's sane range"
                    raise _Diverged(f"{reason} at t={time_label(native.state.t_trial)} s")
                if status == native_loop.EVENT:
                    self._switch(native.state.event)
                break

    def _take_rows(self) -> None:
        """Write the rows the C loop has computed."""
        if self.native.state.n_rows:
            times, signals = self.native.take_rows()
            for time, values in zip(times.tolist(), self.record.table(signals)):
                self.sink.row(time_label(time), values)
            self.next_row = self.native.state.next_row
            self.progress.update(time)


def loop_eigenvalue_estimate(scenario: Scenario) -> float:
    """Largest modulus (1/s) of the eigenvalues of the loop linearised at the start state.

    The arm is linearised at its initial state, x_dot = A x + B tau, with A = [[0, I],
    [-M^-1 K, -M^-1 D]] (velocity terms vanish at rest) and B = [0; M^-1 B_tau], evaluated by
    differences of ``ArmModel.derivative``; the controller contributes its linear part in
    (e, e_dot) with the start weights: Lewis's tau = (Kv + Kz (||Z||_F + Zm)) r, r = e_dot + Lambda e
    (eq. 11), so tau = -K_d (C q_dot + Lambda C q) + terms independent of the arm's state; the
    proposed law (eq. 8) has no linear part (the sgn term is not linearisable, the network output
    is zero with zero weights), leaving the arm's own eigenvalues.
    """
    loop = ClosedLoop(configured_slaves(scenario))
    x0 = loop.s0[:loop.n_x]
    linear = linearise(loop.model, x0, loop.alpha)
    A = linear.A
    gains = loop.law.feedback_gains(loop.s0[loop.n_x:])
    if gains is not None:
        K_d, Lambda = gains
        r_of_x = np.hstack([np.diag(Lambda) @ loop.C, loop.C])     # r = -(Lambda C q + C q_dot) + ...
        A = A - linear.B @ np.diag(K_d) @ r_of_x
    return float(np.max(np.abs(np.linalg.eigvals(A))))
