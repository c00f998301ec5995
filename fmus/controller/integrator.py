"""Integration of the weight tuning ODE over one communication step with the inputs held.

A co-simulation slave sees its inputs only at communication points, so over a step [t, t + h] the
weights obey dz/dt = f(z; u) with the inputs u frozen at their values at t. This ODE is integrated
with the classic fourth-order Runge-Kutta method on substeps dt chosen before each substep as

    dt <= max_substep    and    dt * rate_bound(z; u) <= RATE_STEP_PRODUCT,

where rate_bound (see ``NNTuningLaw.rate_bound``) is an upper bound of the spectral radius of the
Jacobian df/dz. RK4 is stable for |lambda dt| < 2.78; at |lambda dt| <= 0.25 its relative error per
substep on a mode exp(lambda t) is below 0.25^5 / 120 < 1e-5, and the bound over-estimates |lambda|,
so the learning dynamics are resolved whatever the gains and signal sizes. For the paper's start of
run (zero weights, y_d(0) = (0, 1), arm at rest at zero) the bound is about 55 1/s for the proposed
law (E = Q = 90), which then runs on the max_substep cap (default 1 ms, one substep per default
communication step, |lambda dt| <= 0.06), and about 2.6e4 1/s for Lewis's law (F = G = 1000,
||r|| about 10), which takes substeps of about 1e-5 s until its filtered error has decayed.
"""

import math
from typing import Callable, Optional, Sequence

import numpy as np

from .laws import NNTuningLaw

RATE_STEP_PRODUCT = 0.25
DEFAULT_MAX_SUBSTEP = 1e-3
MAX_SUBSTEPS = 1_000_000


def rk4_step(f: Callable[[np.ndarray], np.ndarray], z: np.ndarray, dt: float) -> np.ndarray:
    """One classic RK4 step of dz/dt = f(z)."""
    k1 = f(z)
    k2 = f(z + 0.5 * dt * k1)
    k3 = f(z + 0.5 * dt * k2)
    k4 = f(z + dt * k3)
    return z + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def integrate_weights(law: NNTuningLaw, z: np.ndarray, h: float, inputs: Sequence[np.ndarray],
                      max_substep: float = DEFAULT_MAX_SUBSTEP) -> Optional[np.ndarray]:
    """Weights after a step h (s) from z, with ``inputs`` = (e, e_dot, y_d, y_d_dot, y_d_ddot) held.

    Returns the new weight vector, or None if it stopped being finite or would need more than
    MAX_SUBSTEPS substeps (a diverging learning law).
    """
    def f(w: np.ndarray) -> np.ndarray:
        return law.derivative(w, *inputs)

    remaining = h
    substeps = 0
    while remaining > 0.0:
        rate = law.rate_bound(z, *inputs)
        if not math.isfinite(rate):
            return None
        dt_allowed = min(max_substep, RATE_STEP_PRODUCT / rate) if rate > 0.0 else max_substep
        n_left = max(1, math.ceil(remaining / dt_allowed - 1e-9))
        substeps += 1
        if substeps + n_left > MAX_SUBSTEPS:
            return None
        dt = remaining / n_left
        z = rk4_step(f, z, dt)
        remaining = remaining - dt if n_left > 1 else 0.0
    return z if np.all(np.isfinite(z)) else None
