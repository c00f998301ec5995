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
(I - gamma h J) k = r reduce to one n x n system with S = M0 + gamma h D + (gamma h)^2 K, inverted once per
step.

Error control: the local error is the difference to the embedded solution, in a weighted RMS norm with
tolerances ``rtol`` and ``atol``; the step size follows the usual controller (safety 0.9, exponent 1/3,
change limited to [0.2, 4]). Every communication step ends exactly on its end time and the internal step
size carries over between communication steps, so results do not depend on the communication step the
master picks.
"""
import math

import numpy as np

# ROS34PW2 in the classical form (I - gamma h J) k_i = h f(y + sum_j A_ij k_j) + h J sum_j G_ij k_j
GAMMA = 4.3586652150845900e-01
A = ((), (8.7173304301691801e-01,), (8.4457060015369423e-01, -1.1299064236484185e-01), (0.0, 0.0, 1.0))
G = ((), (-8.7173304301691801e-01,), (-9.0338057013044082e-01, 5.4180672388095326e-02),
     (2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01))
B = (2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00, 4.3586652150845900e-01)
B_EMBEDDED = (3.7810903145819369e-01, -9.6042292212423178e-02, 5.0e-01, 2.1793326075422950e-01)
B_ERROR = tuple(b - e for b, e in zip(B, B_EMBEDDED))


class StepFailure(RuntimeError):
    """The integrator could not meet its tolerance (step size underflow or non-finite state)."""


class Ros34pw2Integrator:
    """Adaptive ROS34PW2 integration of ``model`` (an ``ArmModel``) with the torque held over each call."""

    def __init__(self, model, rtol=1e-5, atol=1e-8, h_initial=1e-4, h_min=1e-12):
        self.model = model
        self.rtol, self.atol = rtol, atol
        self.h = h_initial          # internal step size carried between calls (part of the FMU state)
        self.h_min = h_min
        n = model.n_q
        self._k = np.diag(model.K).copy()
        self._dmp = np.diag(model.D).copy()
        self._n = n
        self.steps = 0              # accepted internal steps, for diagnostics
        self.rejected = 0

    def _force(self, q, v, tau):
        """M(q) and the generalised force F = B tau - C qdot - D qdot - K q."""
        M, h = self.model._mass_and_bias(q, v, self.model._p)
        F = -np.asarray(h) - self._dmp * v - self._k * q
        F[0] += tau[0]
        F[1] += tau[1]
        return np.array(M), F

    def _step(self, x, tau, h):
        """One ROS34PW2 step of size h: (new state, local error estimate)."""
        n = self._n
        k, dmp = self._k, self._dmp
        M0, F0 = self._force(x[:n], x[n:], tau)
        gh = GAMMA * h
        S = M0.copy()
        S[np.diag_indices(n)] += gh * dmp + gh * gh * k
        S_inv = np.linalg.inv(S)
        stages = []
        for i in range(4):
            if i == 0:
                M0_acc = F0                     # M0 times the acceleration at the stage point
                u = w = 0.0                     # sum_j G_ij k_j, position and velocity parts
                v = x[n:]
            else:
                y = x + sum(a * kj for a, kj in zip(A[i], stages))
                Mi, Fi = self._force(y[:n], y[n:], tau)
                M0_acc = M0 @ np.linalg.solve(Mi, Fi)
                v = y[n:]
                g = sum(c * kj for c, kj in zip(G[i], stages))
                u, w = g[:n], g[n:]
            # right-hand side r = h f(y_i) + h J g, then (I - gamma h J) k = r solved via S
            r1 = h * (v + w)
            M0_r2 = h * (M0_acc - k * u - dmp * w)
            kb = S_inv @ (M0_r2 - gh * k * r1)
            stages.append(np.concatenate([r1 + gh * kb, kb]))
        x_new = x + sum(b * kj for b, kj in zip(B, stages))
        return x_new, sum(e * kj for e, kj in zip(B_ERROR, stages))

    def advance(self, x, tau, duration):
        """Integrate from state x over ``duration`` seconds with torque ``tau`` held; return the new state."""
        t, x = 0.0, np.asarray(x, float)
        while duration - t > 1e-15 * max(1.0, duration):
            h = min(self.h, duration - t)
            x_new, err = self._step(x, tau, h)
            scale = self.atol + self.rtol * np.maximum(np.abs(x), np.abs(x_new))
            e = math.sqrt(float(np.mean((err / scale) ** 2)))
            if not math.isfinite(e):
                e = 1e10
            factor = min(4.0, max(0.2, 0.9 * e ** (-1.0 / 3.0))) if e > 0 else 4.0
            if e <= 1.0:
                t += h
                x = x_new
                self.steps += 1
                if h == self.h or factor < 1.0:  # a step shortened to hit the end says nothing new
                    self.h = h * factor
            else:
                self.rejected += 1
                self.h = h * factor
            if self.h < self.h_min:
                raise StepFailure(f"step size {self.h:.3g} s below {self.h_min:.3g} s at t + {t:.6g} s")
        return x
