"""The consistent interface values of one communication step of the implicit master.

Unknowns: U, the values of the outputs that feed torn inputs (`torn_inputs`), held by the holders
over the step. Stepping the loop with U held gives those outputs at the step's end, G(U); the step
is consistent when the residual r(U) = U - G(U) is zero (the coupling of Kübler and Schiehlen 2000
and of Sicklinger et al. 2014, with the interface Jacobian by finite differences).

`InterfaceSolver.solve` does not step anything: it is given `evaluate`, the master's cheap model of
G around the last exact evaluation (the holders' outputs affine in U with the step sensitivities,
the followers evaluated exactly through their direct feedthrough), and returns the U that makes
the model consistent; the master steps the loop with it and calls `solve` again, until U no longer
moves. Each call of `evaluate` is one *evaluation* (counted). Per component k of U:

* smooth: Newton's method on the smooth components together, with J = I - dG/dU, dG/dU by central
  differences of `evaluate` (one-sided where the two sides disagree: the increment straddles a jump
  of G), kept from step to step and refreshed when Newton contracts slowly;
* switching: where G_k jumps (a switching feedthrough such as Kp sgn(e)) and r_k changes sign
  across the jump, no U_k solves r_k = 0. The consistent value is Filippov's: the convex
  combination of the two sides of the jump that keeps the switching output on its surface at the
  step's end (the implicit discretization of sliding modes, Acary and Brogliato 2010). It is the
  location of the jump along U_k, found by a search on the sign of r_k along U_k (`_Bracket`): a
  bracket from the predicted value, widened geometrically until r_k changes sign, then regula
  falsi (Illinois), which converges superlinearly on a root and like bisection on a jump; the value
  returned is the chord's zero in the final bracket, the convexified value. The switching
  components are searched together, each evaluation serving all of them (each r_k read at its own
  coordinate: the coupling of one component's jump location to the others' values is left to the
  next pass, which confirms or moves every location). A component becomes switching when a Newton
  step reverses the sign of its residual without reducing it (it crossed a jump) and stays so
  while the search finds a jump, warm-started from the previous step.

`Predictor` gives each step's first U. Tolerance of component k: atol * nominal_k + rtol |U_k|.
"""
from __future__ import annotations

from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

#: A Newton step that reverses the sign of a residual component and leaves more than this fraction
#: of it has crossed a jump of G (or met a strong non-linearity): the component is searched in 1-D.
JUMP_RATIO = 0.1
#: A final bracket across which r_k changes by more than this many times the smooth slope |J_kk|
#: times its width holds a jump, not a root.
JUMP_SLOPE = 10.0
#: Newton steps shrinking by less than this factor refresh dG/dU.
SLOW_CONTRACTION = 0.3
#: The model is solved to this fraction of the tolerance, so that the accepted values are smooth
#: enough in time for `Predictor` to predict them within the tolerance.
PRECISION = 0.5
#: Bracket widening factor of the one-dimensional search.
WIDEN = 4.0
#: The search's bracket starts at this many times the prediction error of the component.
PREDICTION_MARGIN = 2.0
MAX_PASSES = 8
MAX_NEWTON = 8
MAX_WIDENINGS = 40
MAX_REFINEMENTS = 80

SMOOTH, JUMP = "smooth", "jump"

Evaluate = Callable[[np.ndarray], np.ndarray]


class InterfaceSolver:
    """Solves U = G(U) on the master's model of one step; keeps what carries over to the next step
    (dG/dU, which components are switching) and counts its evaluations."""

    def __init__(self, n: int, rtol: float, atol: float, nominal: Sequence[float]):
        self.n, self.rtol = n, rtol
        self.atol = atol * np.asarray(nominal, float)
        self.dG: Optional[np.ndarray] = None        # dG/dU
        self.switching = np.zeros(n, bool)
        self.evaluations = self.jacobians = 0
        self._evaluate: Evaluate = lambda U: U

    def tolerance(self, U: np.ndarray) -> np.ndarray:
        return self.atol + self.rtol * np.abs(U)

    def forget_jacobian(self) -> None:
        """dG/dU is refreshed at the next solve (the master's model changed)."""
        self.dG = None

    def solve(self, evaluate: Evaluate, U_b: np.ndarray, G_b: np.ndarray,
              widths: Optional[np.ndarray] = None) -> np.ndarray:
        """The consistent U of the model `evaluate`, starting from U_b with G(U_b) = G_b (after
        `MAX_PASSES` passes, the last U reached).

        widths: per component, the first bracket half-width of the search of a switching
        component (default: its tolerance).
        """
        self._evaluate = evaluate
        goal = PRECISION * self.tolerance(U_b)
        widths = goal.copy() if widths is None else np.maximum(widths, goal)
        U, r = U_b.copy(), U_b - G_b
        if self.dG is None:
            self._refresh_jacobian(U, r, self.tolerance(U_b))
        for _ in range(MAX_PASSES):
            start = U.copy()
            switching = np.flatnonzero(self.switching)
            if switching.size:
                U, r = self._search(U, r, switching, widths, goal)
                widths[switching] = goal[switching]
            smooth = np.flatnonzero(~self.switching)
            if smooth.size:
                if r is None:
                    r = self._residual(U)
                U, r, jumps = self._newton(U, r, smooth, goal)
                for k, width in jumps:
                    self.switching[k] = True
                    widths[k] = width
            if np.all(np.abs(U - start) <= goal):
                break
        return U

    # -- evaluations -------------------------------------------------------------------------------
    def _residual(self, U: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        return U - self._evaluate(U)

    def _refresh_jacobian(self, U: np.ndarray, r: np.ndarray, tol: np.ndarray) -> None:
        """dG/dU at U by central differences with increments `tol`; where the forward and backward
        differences disagree by more than their mean, the increment straddles a jump of G and the
        smaller one-sided difference (the smooth side's) is kept."""
        self.jacobians += 1
        G = U - r
        dG = np.empty((self.n, self.n))
        for j in range(self.n):
            step = np.zeros(self.n)
            step[j] = tol[j]
            forward = (U + step - self._residual(U + step) - G) / tol[j]
            backward = (G - (U - step - self._residual(U - step))) / tol[j]
            agree = np.abs(forward - backward) <= 0.5 * (np.abs(forward) + np.abs(backward))
            one_sided = np.where(np.abs(forward) < np.abs(backward), forward, backward)
            dG[:, j] = np.where(agree, 0.5 * (forward + backward), one_sided)
        self.dG = dG

    def _slope(self, k: int) -> float:
        """dr_k/dU_k on the smooth parts, 1 - dG_kk/dU_k (1 when it vanishes)."""
        slope = 1.0 - self.dG[k, k]
        return slope if slope != 0.0 else 1.0

    # -- Newton on the smooth components -------------------------------------------------------------
    def _newton(self, U: np.ndarray, r: np.ndarray, smooth: np.ndarray,
                tol: np.ndarray) -> Tuple[np.ndarray, np.ndarray, List[Tuple[int, float]]]:
        """Newton steps on the components `smooth`, the others fixed, until the step is within the
        tolerance; returns (U, r, jumps), jumps being (component, step length) of the components
        whose residual a step reversed without reducing it (they are searched in 1-D next)."""
        previous = None
        for _ in range(MAX_NEWTON):
            step = self._newton_step(r, smooth)
            size = np.max(np.abs(step) / tol[smooth])
            if size <= 1.0:
                break
            if previous is not None and size > SLOW_CONTRACTION * previous:
                self._refresh_jacobian(U, r, tol)
                step = self._newton_step(r, smooth)
                size = np.max(np.abs(step) / tol[smooth])
            trial = U.copy()
            trial[smooth] += step
            r_trial = self._residual(trial)
            crossed = (np.sign(r_trial[smooth]) == -np.sign(r[smooth])) & \
                      (np.abs(r_trial[smooth]) > JUMP_RATIO * np.abs(r[smooth])) & (np.abs(step) > tol[smooth])
            U, r, previous = trial, r_trial, size
            if crossed.any():
                return U, r, [(int(k), float(abs(s))) for k, s in zip(smooth[crossed], step[crossed])]
        return U, r, []

    def _newton_step(self, r: np.ndarray, smooth: np.ndarray) -> np.ndarray:
        J = np.eye(self.n)[np.ix_(smooth, smooth)] - self.dG[np.ix_(smooth, smooth)]
        try:
            return -np.linalg.solve(J, r[smooth])
        except np.linalg.LinAlgError:
            return -np.linalg.lstsq(J, r[smooth], rcond=None)[0]

    # -- search of the switching components ------------------------------------------------------------
    def _search(self, U: np.ndarray, r: Optional[np.ndarray], components: np.ndarray, widths: np.ndarray,
                goal: np.ndarray) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Locate where r_k changes sign along U_k near U[k], for every k in `components` at once
        (r: the residual at U, or None if unknown); returns U moved to the locations and the residual
        there if an evaluation was made at exactly that point (else None). A component whose search
        finds no sign change, or a root rather than a jump, becomes smooth."""
        brackets = [_Bracket(float(U[k]), None if r is None else float(r[k]), float(widths[k]), float(goal[k]),
                             self._slope(k)) for k in components]
        trial, r_trial = U.copy(), r
        while not all(b.done for b in brackets):
            trial = U.copy()
            for k, bracket in zip(components, brackets):
                trial[k] = bracket.next_point()
            r_trial = self._residual(trial)
            if not np.all(np.isfinite(r_trial)):
                break
            for k, bracket in zip(components, brackets):
                bracket.update(float(trial[k]), float(r_trial[k]))
        located = U.copy()
        for k, bracket in zip(components, brackets):
            located[k] = bracket.x
            self.switching[k] = bracket.kind == JUMP
        return located, (r_trial if np.array_equal(located, trial) else None)


class _Bracket:
    """The search of one switching component (`InterfaceSolver._search`): a state machine fed with
    r_k at the points it asks for, until `done`; then `x` is the location and `kind` JUMP, SMOOTH
    (a root) or None (no sign change found: x is the start)."""

    def __init__(self, x0: float, r0: Optional[float], width: float, goal: float, slope: float):
        self.x0, self.width, self.goal, self.slope = x0, width, goal, slope
        self.x, self.kind, self.done = x0, None, False
        self.points: List[Tuple[float, float]] = []         # (U_k, r_k) met, for the start
        self.reversed = False
        self.widenings = self.refinements = 0
        if r0 is None:
            self.phase = "pair"                              # probe both sides of x0 first
        elif r0 == 0.0:
            self.kind, self.done = SMOOTH, True
        else:
            self.points.append((x0, r0))
            self._walk(x0, r0, -np.sign(r0 * slope))

    # -- phases --------------------------------------------------------------------------------------
    def _walk(self, a: float, r_a: float, direction: float) -> None:
        """Walk from the point a already met in `direction`, steps growing by `WIDEN`."""
        self.phase, self.a, self.r_a, self.direction = "walk", a, r_a, direction
        self.step = abs(a - self.x0) * WIDEN or self.width

    def _refine(self, a: float, r_a: float, b: float, r_b: float) -> None:
        self.phase = "refine"
        self.a, self.r_a, self.b, self.r_b = a, r_a, b, r_b
        self.f_a, self.f_b = r_a, r_b          # the chord's values (Illinois halves the one kept twice)
        self.kept = 0
        self.widths = [np.inf, np.inf, abs(b - a)]      # the bracket's last three widths
        self._finish_if_narrow()

    def _finish_if_narrow(self, force: bool = False) -> None:
        if force or abs(self.b - self.a) <= 2.0 * self.goal:
            theta = self.r_a / (self.r_a - self.r_b)
            self.x = self.a + theta * (self.b - self.a)
            jump = abs(self.r_b - self.r_a) > JUMP_SLOPE * abs(self.slope) * abs(self.b - self.a)
            self.kind, self.done = (JUMP if jump else SMOOTH), True

    def next_point(self) -> float:
        if self.done:
            return self.x
        if self.phase == "pair":
            return self.x0 - self.width if not self.points else self.x0 + self.width
        if self.phase == "walk":
            return self.x0 + self.direction * self.step
        a, b = self.a, self.b
        c = b - self.f_b * (b - a) / (self.f_b - self.f_a)
        if self.widths[-1] > 0.5 * self.widths[-3] or not min(a, b) < c < max(a, b):
            c = 0.5 * (a + b)                   # regula falsi stalls (one end kept): bisect
        return c

    def update(self, c: float, r_c: float) -> None:
        if self.done:
            return
        if self.phase == "pair":
            self.points.append((c, r_c))
            if len(self.points) == 2:
                (lo, r_lo), (hi, r_hi) = self.points
                if np.sign(r_lo) != np.sign(r_hi):
                    self._refine(lo, r_lo, hi, r_hi)
                else:                            # walk on from the side where |r_k| is smaller
                    a, r_a = (lo, r_lo) if abs(r_lo) < abs(r_hi) else (hi, r_hi)
                    self._walk(a, r_a, np.sign(a - self.x0))
            return
        if self.phase == "walk":
            if np.sign(r_c) != np.sign(self.r_a):
                self._refine(self.a, self.r_a, c, r_c)
            elif self.widenings >= MAX_WIDENINGS:
                self.done = True
            elif abs(r_c) > abs(self.r_a) and len(self.points) + self.widenings > 1 and not self.reversed:
                self.reversed = True         # moving away from the sign change: the other way
                side = [(x, r) for x, r in self.points if np.sign(x - self.x0) != np.sign(self.direction)]
                self._walk(*min(side, key=lambda p: abs(p[0] - self.x0)), -self.direction)
            else:
                self.a, self.r_a = c, r_c
                self.step *= WIDEN
                self.widenings += 1
            return
        if abs(r_c) <= abs(self.slope) * self.goal:      # a root within the goal
            self.x, self.kind, self.done = c, SMOOTH, True
            return
        if np.sign(r_c) == np.sign(self.r_b):
            self.b, self.r_b, self.f_b = c, r_c, r_c
            self.f_a = 0.5 * self.f_a if self.kept == -1 else self.f_a
            self.kept = -1
        else:
            self.a, self.r_a, self.f_a = c, r_c, r_c
            self.f_b = 0.5 * self.f_b if self.kept == 1 else self.f_b
            self.kept = 1
        self.widths = self.widths[1:] + [abs(self.b - self.a)]
        self.refinements += 1
        self._finish_if_narrow(force=self.refinements >= MAX_REFINEMENTS)


class Predictor:
    """Each step's first interface values, extrapolated from the accepted ones.

    Per component the rule that predicted the last accepted values best (errors averaged with
    weights halving per step): polynomial extrapolation of degree 0, 1 or 2 of the last values, or
    of every other value (exact for c + d k + (b + b' k) (-1)^k and its quadratic analogue: an
    implicit sliding-mode step alternates the torque while a relative-degree-two output stays on
    its surface, and the alternation's amplitude drifts).
    """

    #: Coefficients on (U_k, U_{k-1}, ...).
    RULES = ((1.0,), (2.0, -1.0), (3.0, -3.0, 1.0),
             (0.0, 1.0), (0.0, 2.0, 0.0, -1.0), (0.0, 3.0, 0.0, -3.0, 0.0, 1.0))

    def __init__(self, n: int):
        self.history: List[np.ndarray] = []          # accepted values, the newest first
        self.errors = np.zeros((len(self.RULES), n))
        self.chosen = np.zeros(n, int)

    def _predictions(self, history: Sequence[np.ndarray]) -> np.ndarray:
        """One row per rule; a rule needing more history than there is predicts like the constant one."""
        return np.array([sum(c * u for c, u in zip(rule, history)) if len(history) >= len(rule) else history[0]
                         for rule in self.RULES])

    def predict(self, start: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(U, error): the prediction of the next values (`start` before any is accepted) and each
        component's expected error (`PREDICTION_MARGIN` times the chosen rule's average error)."""
        if not self.history:
            return start.copy(), np.zeros_like(start)
        predictions = self._predictions(self.history)
        columns = np.arange(predictions.shape[1])
        return (predictions[self.chosen, columns],
                PREDICTION_MARGIN * self.errors[self.chosen, columns])

    def accept(self, U: np.ndarray) -> None:
        if self.history:
            self.errors = 0.5 * self.errors + 0.5 * np.abs(self._predictions(self.history) - U)
            self.chosen = np.argmin(self.errors, axis=0)
        self.history = [U.copy()] + self.history[:max(map(len, self.RULES)) - 1]
