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
  location of the jump along U_k, found by a search on the sign of r_k along U_k, the other
  components fixed (`_Bracket`): a walk from U_k past the expected location, steps growing
  geometrically until r_k changes sign, then bisection while the bracket holds a jump (r_k changes
  across it by far more than its smooth slope allows: the values on the two sides say nothing of
  where the jump is) and regula falsi (Illinois), which converges superlinearly, on a root; the
  value returned is the chord's zero in the final bracket, the convexified value. The switching
  components are searched one after the other, the least coupled first, in passes until none
  moves: the jump of one moves with the others' values (where the plant's outputs cross a
  switching surface depends on all the torques), by a coupling B, U_k + sum_j B_kj U_j being
  constant along the jump, that is learned from successive locations (Broyden's update) and kept
  from step to step, and tells each search where to expect the jump after the others moved. A
  component becomes switching when a Newton step reverses the sign of its residual without
  reducing it (it crossed a jump), and stays so while its search finds a jump, starting each step
  from the predicted value.

`Predictor` gives each step's first U. Tolerance of component k: atol * nominal_k + rtol |U_k|.
"""
from __future__ import annotations

import math
from itertools import zip_longest
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

#: A Newton step that reverses the sign of a residual component and leaves more than this fraction
#: of it has crossed a jump of G (or met a strong non-linearity): the component is searched in 1-D.
JUMP_RATIO = 0.1
#: A final bracket across which r_k changes by more than this many times the smooth slope |J_kk|
#: times its width holds a jump, not a root.
JUMP_SLOPE = 10.0
#: Newton steps shrinking by less than this factor refresh dG/dU.
SLOW_CONTRACTION = 0.3
#: The model is solved to this fraction of the tolerance: a jump located to +-PRECISION tolerances,
#: which the master's check after stepping with it accepts (the model's own error is smaller).
PRECISION = 0.5
#: The coupling of two switching components is learned from locations at least this many goals apart.
COUPLING_EVIDENCE = 4.0
#: Bracket widening factor of the one-dimensional search.
WIDEN = 4.0
#: A switching component's jump is expected within this many times its prediction error.
PREDICTION_MARGIN = 2.0
MAX_PASSES = 8
MAX_NEWTON = 8
MAX_WIDENINGS = 12
MAX_REFINEMENTS = 80

SMOOTH, JUMP = "smooth", "jump"

Evaluate = Callable[[np.ndarray], np.ndarray]


# -- the small operations of the solver and the master, in an order the C of the implicit master's
# step (cosim/native/implicit_step.c) repeats exactly, so its results are the same bit for bit --------
def dot(a: np.ndarray, b: np.ndarray) -> float:
    """sum_i a_i b_i, summed from 0 in order."""
    total = 0.0
    for x, y in zip(a.tolist(), b.tolist()):
        total += x * y
    return total


def matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """M v, each component summed from 0 over the columns in order."""
    return np.array([dot(row, v) for row in M], float).reshape(M.shape[0])


def pseudo_inverse(J: np.ndarray) -> np.ndarray:
    """np.linalg.pinv of J; NaN where it does not converge (J not finite), so that the Newton step
    made with it leaves the finite numbers and the master ends the run as diverged."""
    try:
        return np.linalg.pinv(J)
    except np.linalg.LinAlgError:
        return np.full_like(J, np.nan)


def inverse(J: np.ndarray) -> np.ndarray:
    """J^-1 by Gauss-Jordan elimination with partial pivoting (the first largest pivot); the
    pseudo-inverse (`pseudo_inverse`) where a pivot is zero (J singular)."""
    m = J.shape[0]
    A = [row + [1.0 if i == j else 0.0 for j in range(m)] for i, row in enumerate(J.tolist())]
    for c in range(m):
        p = max(range(c, m), key=lambda i: abs(A[i][c]))
        if A[p][c] == 0.0:
            return pseudo_inverse(J)
        A[c], A[p] = A[p], A[c]
        pivot = A[c][c]
        A[c] = [x / pivot for x in A[c]]
        for i in range(m):
            if i != c:
                f = A[i][c]
                A[i] = [x - f * y for x, y in zip(A[i], A[c])]
    return np.array([row[m:] for row in A], float).reshape(m, m)


class InterfaceSolver:
    """Solves U = G(U) on the master's model of one step; keeps what carries over to the next step
    (dG/dU, which components are switching) and counts its evaluations."""

    def __init__(self, n: int, rtol: float, atol: float, nominal: np.ndarray):
        self.n, self.rtol = n, rtol
        self.atol = atol * np.asarray(nominal, float)
        self.dG: Optional[np.ndarray] = None        # dG/dU
        self.coupling = np.zeros((n, n))            # B of the module docstring (`_learn_coupling`)
        self.switching = np.zeros(n, bool)
        self.evaluations = self.jacobians = 0
        self._evaluate: Evaluate = lambda U: U
        self._inverses: Dict[bytes, np.ndarray] = {}   # of J per smooth set, for the current dG/dU
        self._inverses_of = -1                          # the refresh (count of `jacobians`) they belong to

    def tolerance(self, U: np.ndarray) -> np.ndarray:
        return self.atol + self.rtol * np.abs(U)

    def state(self) -> Dict[str, np.ndarray]:
        """What carries over to the next step (dG/dU, the coupling, the switching components, the
        counts), as float64 arrays; `restore` sets it back."""
        dG = np.full((self.n, self.n), np.nan) if self.dG is None else self.dG
        return {"dG": dG.copy(), "dG_known": np.array([self.dG is not None], float),
                "coupling": self.coupling.copy(), "switching": self.switching.astype(float),
                "counts": np.array([self.evaluations, self.jacobians], float)}

    def restore(self, state: Dict[str, np.ndarray]) -> None:
        self.dG = state["dG"].copy() if state["dG_known"][0] else None
        self.coupling = state["coupling"].copy()
        self.switching = state["switching"] != 0.0
        self.evaluations, self.jacobians = (int(x) for x in state["counts"])
        self._inverses, self._inverses_of = {}, -1     # recomputed from the restored dG/dU

    def forget_jacobian(self) -> None:
        """dG/dU is refreshed at the next solve (the master's model changed)."""
        self.dG = None

    def solve(self, evaluate: Evaluate, U_b: np.ndarray, G_b: np.ndarray,
              widths: Optional[np.ndarray] = None) -> np.ndarray:
        """The consistent U of the model `evaluate`, starting from U_b with G(U_b) = G_b (after
        `MAX_PASSES` passes, the last U reached).

        widths: per component, how far from U_b a switching component's jump may be expected
        (default, and at least: the goal, `PRECISION` times its tolerance).
        """
        self._evaluate = evaluate
        goal = PRECISION * self.tolerance(U_b)
        widths = goal.copy() if widths is None else np.maximum(widths, goal)
        U, r = U_b.copy(), U_b - G_b
        if self.dG is None:
            self._refresh_jacobian(U, r, self.tolerance(U_b))
        last: Dict[int, np.ndarray] = {int(k): U_b for k in self.switching.nonzero()[0]}
        for _ in range(MAX_PASSES):
            start = U.copy()
            switching = self.switching.nonzero()[0]
            if switching.size:
                U, r = self._search(U, r, switching, widths, goal, last)
                widths[switching] = goal[switching]
            smooth = (~self.switching).nonzero()[0]
            if smooth.size:
                if r is None:
                    r = self._residual(U)
                U, r, jumps = self._newton(U, r, smooth, goal)
                for k, width in jumps:
                    self.switching[k] = True
                    widths[k] = width
            if (np.abs(U - start) <= goal).all():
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

    def _jacobian(self) -> np.ndarray:
        """dG/dU; `solve` computes it before any pass reads it."""
        assert self.dG is not None, "dG/dU is read before solve computed it"
        return self.dG

    def _slope(self, k: int) -> float:
        """dr_k/dU_k on the smooth parts, 1 - dG_kk/dU_k (1 when it vanishes)."""
        slope = 1.0 - float(self._jacobian()[k, k])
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
            size = (np.abs(step) / tol[smooth]).max()
            if size <= 1.0:
                break
            if previous is not None and size > SLOW_CONTRACTION * previous:
                self._refresh_jacobian(U, r, tol)
                step = self._newton_step(r, smooth)
                size = (np.abs(step) / tol[smooth]).max()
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
        """-J^-1 r on the smooth components, J = I - dG/dU there (its inverse kept for each set of
        smooth components met while dG/dU stays the same: the set changes as components switch)."""
        if self._inverses_of != self.jacobians:
            self._inverses, self._inverses_of = {}, self.jacobians
        key = smooth.tobytes()
        kept = self._inverses.get(key)
        if kept is None:
            J = np.eye(smooth.size) - self._jacobian()[np.ix_(smooth, smooth)]
            kept = self._inverses[key] = inverse(J)
        return -matvec(kept, r[smooth])

    # -- search of the switching components ------------------------------------------------------------
    def _search(self, U: np.ndarray, r: Optional[np.ndarray], components: np.ndarray, widths: np.ndarray,
                goal: np.ndarray, last: Dict[int, np.ndarray]) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Locate the sign change of r_k along U_k of each switching component k in `components`, one
        after the other, the others fixed (r: the residual at U, or None if unknown). Each search
        walks from U_k towards where the learned coupling moves the component's last location
        `last[k]` for the others' changes since (`coupling`). Returns U with the locations and the
        residual there if known. A component whose search finds no sign change,
        or a root rather than a jump, becomes smooth."""
        if components.size > 1:
            dependence = np.array([dot(np.abs(self.coupling[k]), goal) / goal[k] for k in components])
            components = components[np.argsort(dependence, kind="stable")]
        for k in components:
            expected = float(U[k])
            if k in last:
                expected = float(last[k][k] + dot(self.coupling[k], last[k] - U))
            bracket = _Bracket(int(k), float(U[k]), r, float(widths[k]), float(goal[k]), self._slope(k), expected)
            trial, r_trial = U.copy(), r
            while not bracket.done:
                trial[k] = bracket.next_point()
                r_trial = self._residual(trial)
                if not math.isfinite(r_trial.sum()):
                    break
                bracket.update(float(trial[k]), r_trial)
            self.switching[k] = bracket.kind == JUMP
            evaluated_there = float(trial[k]) == bracket.x
            U = U.copy()
            U[k] = bracket.x
            r = bracket.residual if bracket.residual is not None else (r_trial if evaluated_there else None)
            if self.switching[k]:
                if k in last:
                    self._learn_coupling(k, last[k], U, goal)
                last[k] = U.copy()
        return U, r

    def _learn_coupling(self, k: int, previous: np.ndarray, located: np.ndarray, goal: np.ndarray) -> None:
        """Update row k of the coupling from two locations of the jump of component k (Broyden's
        update): the jump lies where U_k + sum_j B_kj U_j is constant, so two locations L, L' give
        dL_k + B_k . dL_others = 0. Only when the others moved by several times their goal (else the
        locations' own error dominates)."""
        moved = located - previous
        moved[k] = 0.0
        norm2 = dot(moved, moved)
        if norm2 == 0.0 or max(map(abs, (moved / goal).tolist())) < COUPLING_EVIDENCE:
            return
        mismatch = float(located[k] - previous[k] + dot(self.coupling[k], moved))
        self.coupling[k] -= mismatch * moved / norm2


def _sign(x: float) -> int:
    return int(x > 0) - int(x < 0)


class _Bracket:
    """The search of one switching component k along U_k (`InterfaceSolver._search`): a state machine
    fed with the residual at the points it asks for, until `done`. Then `x` is the location, `kind`
    JUMP, SMOOTH (a root) or None (no sign change found: x is the start), and `residual` the
    residual at x if known (interpolated across the final bracket, the other components being
    smooth along it)."""

    def __init__(self, k: int, x0: float, r0: Optional[np.ndarray], width: float, goal: float, slope: float,
                 expected: float):
        """Start at x0 (with its residual r0, if known), the sign change expected near `expected`
        within `width`: the walk's first step goes that far past it."""
        self.k, self.x0, self.width, self.goal, self.slope = k, x0, width, goal, slope
        self.expected = expected
        self.x, self.done = x0, False
        self.kind: Optional[str] = None
        self.residual: Optional[np.ndarray] = None
        self.points: List[Tuple[float, np.ndarray]] = []     # the points met before the bracket
        self.reversed = False
        self.widenings = self.refinements = 0
        self.phase = "centre"
        if r0 is not None:
            self._centre(r0)

    # -- phases --------------------------------------------------------------------------------------
    def _centre(self, r0: np.ndarray) -> None:
        """The residual at the start is known: done on a root, else walk towards the sign change."""
        self.points.append((self.x0, r0))
        r0_k = float(r0[self.k])
        if r0_k == 0.0:
            self.kind, self.done, self.residual = SMOOTH, True, r0
        else:
            self._walk(self.x0, r0, -_sign(r0_k * self.slope))

    def _walk(self, a: float, r_a: np.ndarray, direction: float) -> None:
        """Walk from the point a already met in `direction`, steps growing by `WIDEN`, the first one
        past the expected location by the width."""
        self.phase, self.a, self.r_a, self.direction = "walk", a, r_a, direction
        self.r_a_k = float(r_a[self.k])
        self.step = max(self.width, direction * (self.expected - self.x0) + self.width)

    def _refine(self, a: float, r_a: np.ndarray, b: float, r_b: np.ndarray) -> None:
        self.phase = "refine"
        self.a, self.r_a, self.b, self.r_b = a, r_a, b, r_b
        self.r_a_k, self.r_b_k = float(r_a[self.k]), float(r_b[self.k])
        self.f_a, self.f_b = self.r_a_k, self.r_b_k    # the chord's values (Illinois halves the one kept twice)
        self.kept = 0
        self.widths = [np.inf, np.inf, abs(b - a)]      # the bracket's last three widths
        self._finish_if_narrow()

    def _holds_jump(self) -> bool:
        """r_k changes across the bracket by more than `JUMP_SLOPE` times its smooth slope allows."""
        return abs(self.r_b_k - self.r_a_k) > JUMP_SLOPE * abs(self.slope) * abs(self.b - self.a)

    def _finish_if_narrow(self, force: bool = False) -> None:
        if force or abs(self.b - self.a) <= 2.0 * self.goal:
            theta = self.r_a_k / (self.r_a_k - self.r_b_k)
            self.x = self.a + theta * (self.b - self.a)
            self.residual = self.r_a + theta * (self.r_b - self.r_a)
            self.kind, self.done = (JUMP if self._holds_jump() else SMOOTH), True

    def next_point(self) -> float:
        if self.done or self.phase == "centre":
            return self.x
        if self.phase == "walk":
            return self.x0 + self.direction * self.step
        a, b = self.a, self.b
        if self._holds_jump():
            return 0.5 * (a + b)                # the sides' values say nothing of where the jump is
        c = b - self.f_b * (b - a) / (self.f_b - self.f_a)
        if self.widths[-1] > 0.5 * self.widths[-3] or not min(a, b) < c < max(a, b):
            c = 0.5 * (a + b)                   # regula falsi stalls (one end kept): bisect
        return c

    def update(self, c: float, r: np.ndarray) -> None:
        if self.done:
            return
        r_k = float(r[self.k])
        if self.phase == "centre":
            self._centre(r)
        elif self.phase == "walk":
            if _sign(r_k) != _sign(self.r_a_k):
                self._refine(self.a, self.r_a, c, r)
            elif self.widenings >= MAX_WIDENINGS:
                self.done = True
            elif abs(r_k) > abs(self.r_a_k) and not self.reversed:
                self.reversed = True         # moving away from the sign change: the other way
                self._walk(self.x0, self.points[0][1], -self.direction)
            else:
                self.a, self.r_a, self.r_a_k = c, r, r_k
                self.step *= WIDEN
                self.widenings += 1
        elif abs(r_k) <= abs(self.slope) * self.goal:      # a root within the goal
            self.x, self.kind, self.done, self.residual = c, SMOOTH, True, r
        else:
            if _sign(r_k) == _sign(self.r_b_k):
                self.b, self.r_b, self.f_b, self.r_b_k = c, r, r_k, r_k
                self.f_a = 0.5 * self.f_a if self.kept == -1 else self.f_a
                self.kept = -1
            else:
                self.a, self.r_a, self.f_a, self.r_a_k = c, r, r_k, r_k
                self.f_b = 0.5 * self.f_b if self.kept == 1 else self.f_b
                self.kept = 1
            self.widths = self.widths[1:] + [abs(self.b - self.a)]
            self.refinements += 1
            self._finish_if_narrow(force=self.refinements >= MAX_REFINEMENTS)


def _rules_reaching(rules: Sequence[Sequence[float]]) -> List[np.ndarray]:
    """Per age (0 the newest value), the indices of the rules with a coefficient on it."""
    return [np.array([i for i, rule in enumerate(rules) if len(rule) > age]) for age in range(max(map(len, rules)))]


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
    DEPTH = max(map(len, RULES))
    #: RULES as a matrix, one column per age (zeros past a rule's end), and per age the rules reaching it.
    COEFFICIENTS = np.array(list(zip_longest(*RULES, fillvalue=0.0))).T
    REACHING = _rules_reaching(RULES)

    def __init__(self, n: int):
        self.history: List[np.ndarray] = []          # accepted values, the newest first
        self.errors = np.zeros((len(self.RULES), n))
        self.chosen = np.zeros(n, int)
        self.columns = np.arange(n)
        self._predicted: Tuple[object, np.ndarray] = (None, np.zeros(0))   # (history, its predictions)

    def _predictions(self) -> np.ndarray:
        """One row per rule, 0 + c_0 U_k + c_1 U_{k-1} + ... summed in that order (age by age over the
        rules reaching that age); a rule needing more history than there is predicts like the
        constant one. Computed once per history (`predict` and `accept` of a step share it)."""
        if self._predicted[0] is not self.history:
            rows = np.zeros((len(self.RULES), self.errors.shape[1]))
            for age, u in enumerate(self.history):
                reaching = self.REACHING[age]
                rows[reaching] += self.COEFFICIENTS[reaching, age:age + 1] * u
            if len(self.history) < self.DEPTH:
                rows[[len(rule) > len(self.history) for rule in self.RULES]] = self.history[0]
            self._predicted = (self.history, rows)
        return self._predicted[1]

    def predict(self, start: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(U, error): the prediction of the next values (`start` before any is accepted) and each
        component's expected error (`PREDICTION_MARGIN` times the chosen rule's average error)."""
        if not self.history:
            return start.copy(), np.zeros_like(start)
        predictions = self._predictions()
        return (predictions[self.chosen, self.columns],
                PREDICTION_MARGIN * self.errors[self.chosen, self.columns])

    def state(self) -> Dict[str, np.ndarray]:
        """The accepted values kept (newest first, one row each), the rules' errors and choices."""
        return {"history": np.array(self.history, float).reshape(len(self.history), self.errors.shape[1]),
                "errors": self.errors.copy(), "chosen": self.chosen.astype(float)}

    def restore(self, state: Dict[str, np.ndarray]) -> None:
        self.history = [row.copy() for row in state["history"]]
        self.errors = state["errors"].copy()
        self.chosen = state["chosen"].astype(int)

    def accept(self, U: np.ndarray) -> None:
        if self.history:
            self.errors = 0.5 * self.errors + 0.5 * np.abs(self._predictions() - U)
            self.chosen = self.errors.argmin(axis=0)
        self.history = [U.copy()] + self.history[:self.DEPTH - 1]
