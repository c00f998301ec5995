"""Stiff-aware integration of the arm over one communication step, with the torque held.

Why not an explicit method: the reaction of joint 2 acts on link 1's tip slope, a coordinate with very
little inertia (the smallest eigenvalue of M is about 1e-4 kg m^2 with the paper's data), so the
linearised arm has a real eigenvalue near -2000 1/s (c = 0.2) or a very fast lightly damped mode; an
explicit method would need steps set by that mode's stability, not by accuracy.

Method: ROS34PW2, the four-stage Rosenbrock-W method of Rang and Angermann (BIT 45, 2005): third order
for any approximation W of the Jacobian, with an embedded second-order solution for error control,
L-stable and stiffly accurate when W is exact. W is the Jacobian of the linear part of eq. (1) with the
inertia frozen at the step start,

    J = [[0, I], [-M0^-1 K, -M0^-1 D]] ,

which holds all the stiffness (stiffness and damping against small inertia). The stage systems
(I - gamma h J) k = r reduce to one n x n system with S = M0 + gamma h D + (gamma h)^2 K, symmetric
positive definite like M, solved by Cholesky factorisation.

Error control: the local error is the difference to the embedded solution, in a weighted RMS norm with
tolerances ``rtol`` and ``atol``; the step size follows the usual controller (safety 0.9, exponent 1/3,
change limited to [0.2, 4]). Every communication step ends exactly on its end time and the internal step
size carries over between communication steps, so results do not depend on the communication step the
master picks.

The step loop runs as C (``native/integrator.c``, loaded by ``native_library``) when a C compiler is
available; ``advance`` below is its plain-Python twin, written with the same scalar loops.
"""
import math
from typing import Callable, Optional, Sequence

import numpy as np

from . import native_library
from .arm_model import ArmModel, JointVector

#: ``terms(q, qd, p, M, h)``: fills M(q) and h = C(q, qd) qd (a generated ``mass_and_bias``).
Terms = Callable[[np.ndarray, np.ndarray, Sequence[float], np.ndarray, np.ndarray], None]

# ROS34PW2 in the classical form (I - gamma h J) k_i = h f(y + sum_j A_ij k_j) + h J sum_j G_ij k_j
GAMMA = 4.3586652150845900e-01
A = np.array([[0.0, 0.0, 0.0, 0.0],
              [8.7173304301691801e-01, 0.0, 0.0, 0.0],
              [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
              [0.0, 0.0, 1.0, 0.0]])
G = np.array([[0.0, 0.0, 0.0, 0.0],
              [-8.7173304301691801e-01, 0.0, 0.0, 0.0],
              [-9.0338057013044082e-01, 5.4180672388095326e-02, 0.0, 0.0],
              [2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01, 0.0]])
B = np.array([2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00, 4.3586652150845900e-01])
B_EMBEDDED = np.array([3.7810903145819369e-01, -9.6042292212423178e-02, 5.0e-01, 2.1793326075422950e-01])
B_ERROR = B - B_EMBEDDED

#: status codes of ``advance``
OK, STEP_UNDERFLOW, NOT_FINITE = 0, 1, 2
#: slots of the control array carried between calls
H, H_MIN, STEPS, REJECTED = 0, 1, 2, 3


class StepFailure(RuntimeError):
    """The integrator could not meet its tolerance (step size underflow or non-finite state)."""


def failure_message(status: int, control: np.ndarray) -> str:
    """Why `advance` returned `status` (STEP_UNDERFLOW or NOT_FINITE), `control` as it left it."""
    if status == STEP_UNDERFLOW:
        return f"step size {control[H]:.3g} s fell below {control[H_MIN]:.3g} s"
    return "the state or the inertia matrix became non-finite or indefinite"


def cholesky_solve(S: np.ndarray, b: np.ndarray, out: np.ndarray) -> bool:
    """Solve S out = b for symmetric positive definite S (overwritten by its Cholesky factor)."""
    n = S.shape[0]
    for j in range(n):
        d = S[j, j]
        for k in range(j):
            d -= S[j, k] * S[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, n):
            s = S[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= S[i, k] * out[k]
        out[i] = s / S[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= S[k, i] * out[k]
        out[i] = s / S[i, i]
    return True


def generalised_force(q: np.ndarray, v: np.ndarray, tau: np.ndarray, k: np.ndarray, dmp: np.ndarray,
                      p: Sequence[float], terms: Terms, M: np.ndarray, F: np.ndarray) -> None:
    """Fill M with M(q) and F with B tau - C(q, v) v - D v - K q."""
    terms(q, v, p, M, F)
    for i in range(q.shape[0]):
        F[i] = -F[i] - dmp[i] * v[i] - k[i] * q[i]
    F[0] += tau[0]
    F[1] += tau[1]


def advance(x: np.ndarray, tau: np.ndarray, duration: float, control: np.ndarray, rtol: float, atol: float,
            k: np.ndarray, dmp: np.ndarray, p: Sequence[float], terms: Terms) -> int:
    """Integrate x (2n: q then qdot) over ``duration`` with torque ``tau`` held; return the status.

    ``x`` is updated in place only on success; ``control`` = [h, h_min, accepted steps, rejected steps]
    carries the internal step size between calls.
    """
    n = k.shape[0]
    m = 2 * n
    M0 = np.empty((n, n))
    Mi = np.empty((n, n))
    S = np.empty((n, n))
    F = np.empty(n)
    acc = np.empty(n)
    rhs = np.empty(n)
    kb = np.empty(n)
    y = np.empty(m)
    g = np.empty(m)
    stages = np.empty((4, m))
    x_new = np.empty(m)
    state = x.copy()
    t = 0.0
    while duration - t > 1e-15 * max(1.0, duration):
        h = min(control[H], duration - t)
        gh = GAMMA * h
        generalised_force(state[:n], state[n:], tau, k, dmp, p, terms, M0, F)
        for s in range(4):
            if s == 0:
                for i in range(n):
                    acc[i] = F[i]               # M0 times the acceleration at the stage point
                    g[i] = 0.0
                    g[n + i] = 0.0
                    y[i] = state[i]
                    y[n + i] = state[n + i]
            else:
                for i in range(m):
                    ys, gs = state[i], 0.0
                    for j in range(s):
                        ys += A[s, j] * stages[j, i]
                        gs += G[s, j] * stages[j, i]
                    y[i], g[i] = ys, gs
                generalised_force(y[:n], y[n:], tau, k, dmp, p, terms, Mi, F)
                if not cholesky_solve(Mi, F, kb):
                    return NOT_FINITE
                for i in range(n):
                    s_ = 0.0
                    for j in range(n):
                        s_ += M0[i, j] * kb[j]
                    acc[i] = s_
            # right-hand side r = h f(y_s) + h J g, then (I - gamma h J) k = r solved through S
            for i in range(n):
                r1 = h * (y[n + i] + g[n + i])
                stages[s, i] = r1
                rhs[i] = h * (acc[i] - k[i] * g[i] - dmp[i] * g[n + i]) - gh * k[i] * r1
                for j in range(n):
                    S[i, j] = M0[i, j]
                S[i, i] += gh * dmp[i] + gh * gh * k[i]
            if not cholesky_solve(S, rhs, kb):
                return NOT_FINITE
            for i in range(n):
                stages[s, i] += gh * kb[i]
                stages[s, n + i] = kb[i]
        err = 0.0
        for i in range(m):
            xi, ei = state[i], 0.0
            for j in range(4):
                xi += B[j] * stages[j, i]
                ei += B_ERROR[j] * stages[j, i]
            x_new[i] = xi
            scale = atol + rtol * max(abs(state[i]), abs(xi))
            err += (ei / scale) ** 2
        err = math.sqrt(err / m)
        if not math.isfinite(err):
            err = 1e10
        factor = min(4.0, max(0.2, 0.9 * err ** (-1.0 / 3.0))) if err > 0.0 else 4.0
        if err <= 1.0:
            t += h
            state[:] = x_new
            control[STEPS] += 1
            if h == control[H] or factor < 1.0:   # a step shortened to hit the end says nothing new
                control[H] = h * factor
        else:
            control[REJECTED] += 1
            control[H] = h * factor
        if control[H] < control[H_MIN]:
            return STEP_UNDERFLOW
    x[:] = state
    return OK


class Ros34pw2Integrator:
    """Adaptive ROS34PW2 integration of ``model`` (an ``ArmModel``) with the torque held over each call."""

    def __init__(self, model: ArmModel, rtol: float = 1e-4, atol: float = 1e-7, h_initial: float = 1e-4,
                 h_min: float = 1e-12, control: Optional[np.ndarray] = None) -> None:
        """`control`: a float64 array of 4 to keep the control vector in (the FMU keeps it in its
        buffer), else a new one; it is set to [h_initial, h_min, 0, 0]."""
        self.model = model
        self.rtol, self.atol = rtol, atol
        self.control = np.zeros(4) if control is None else control  # carried between calls (FMU state)
        self.control[:] = (h_initial, h_min, 0.0, 0.0)
        self._k = np.ascontiguousarray(np.diag(model.K))
        self._dmp = np.ascontiguousarray(np.diag(model.D))
        self._p = native_library.as_c_array(model.terms_parameters)
        self._tau = np.zeros(2)
        self._x = np.zeros(2 * model.n_q)
        self._lib = native_library.library()
        if self._lib is not None:   # the arrays live as long as the integrator: convert their pointers once
            ptr = native_library.pointer
            self._native_args = (ptr(self._x), ptr(self._tau), ptr(self.control), ptr(self._k), ptr(self._dmp),
                                 ptr(self._p))

    @property
    def steps(self) -> int:
        """Accepted internal steps so far."""
        return int(self.control[STEPS])

    @property
    def rejected(self) -> int:
        """Rejected internal steps so far."""
        return int(self.control[REJECTED])

    def advance(self, x: np.ndarray, tau: JointVector, duration: float) -> np.ndarray:
        """The state after ``duration`` seconds from x with torque ``tau`` held (x is not modified)."""
        self._x[:] = x
        self._tau[0], self._tau[1] = tau[0], tau[1]
        if self._lib is not None:
            px, ptau, pcontrol, pk, pdmp, pp = self._native_args
            status = self._lib.flexarm_advance(*self.model.n_modes, px, ptau, float(duration), pcontrol,
                                               self.rtol, self.atol, pk, pdmp, pp)
        else:
            status = advance(self._x, self._tau, float(duration), self.control, self.rtol, self.atol,
                             self._k, self._dmp, self.model.terms_parameters, self.model.terms)
        if status in (STEP_UNDERFLOW, NOT_FINITE):
            raise StepFailure(failure_message(status, self.control))
        return self._x.copy()
