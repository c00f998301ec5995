"""Desired tip trajectories y_d(t) of the two links with their first and second time derivatives.

Profiles (integer ``profile``; amplitudes A_i in rad, T = t_switch in s):

0. ``PAPER`` - section 5 of the paper: y_1d = sin t, y_2d = cos t for 0 <= t < T, then held at
   sin T, cos T (T = 3 pi / 2 in the paper). The velocity jumps to zero at T (for joint 2 from 1 rad/s).
1. ``STEP`` - y_id = 0 for t < T and A_i for t >= T; the derivatives are zero (the impulse at T is not
   represented).
2. ``SINUSOID`` - y_id = A_i sin(2 pi f_i t + phase_i) for t < T, then held (derivatives zero). With
   A = (1, 1), f = (1 / (2 pi), 1 / (2 pi)) Hz and phase = (0, pi / 2) it is the paper's profile; a
   t_switch beyond the stop time gives a sinusoid that never stops.
3. ``QUINTIC`` - rest-to-rest y_id = A_i p(t / T) with p(u) = 10 u^3 - 15 u^4 + 6 u^5 for
   0 <= t <= T (zero velocity and acceleration at both ends), 0 before t = 0 and A_i after T.

Every function accepts a scalar time or an array of times; results have shape (2,) + shape(t).
"""

import math
from typing import Tuple

import numpy as np
from numpy.typing import ArrayLike

PAPER, STEP, SINUSOID, QUINTIC = 0, 1, 2, 3
PROFILE_NAMES = {PAPER: "paper", STEP: "step", SINUSOID: "sinusoid", QUINTIC: "quintic"}
PAPER_T_SWITCH = 3.0 * math.pi / 2.0


class Trajectory:
    """Desired trajectory of the two tip angles (see the module docstring for the profiles)."""

    def __init__(self, profile: int = PAPER, t_switch: float = PAPER_T_SWITCH, amplitude: ArrayLike = (1.0, 1.0),
                 frequency: ArrayLike = (0.5 / math.pi, 0.5 / math.pi), phase: ArrayLike = (0.0, 0.5 * math.pi)
                 ) -> None:
        if profile not in PROFILE_NAMES:
            raise ValueError(f"profile must be one of {sorted(PROFILE_NAMES)}, got {profile!r}")
        if not (math.isfinite(t_switch) and t_switch > 0.0):
            raise ValueError(f"t_switch must be finite and > 0, got {t_switch!r}")
        self.profile = int(profile)
        self.t_switch = float(t_switch)
        self.amplitude = np.array(amplitude, dtype=float).reshape(2)
        self.frequency = np.array(frequency, dtype=float).reshape(2)
        self.phase = np.array(phase, dtype=float).reshape(2)
        if self.profile == PAPER:
            self.amplitude = np.ones(2)
            self.frequency = np.full(2, 0.5 / math.pi)
            self.phase = np.array([0.0, 0.5 * math.pi])

    def evaluate(self, t: ArrayLike) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_d, y_d_dot, y_d_ddot) at time(s) t, in rad, rad/s, rad/s^2."""
        t = np.asarray(t, dtype=float)
        amp = self.amplitude.reshape((2,) + (1,) * t.ndim)
        if self.profile == STEP:
            y = amp * (t >= self.t_switch)
            zero = np.zeros_like(y)
            return y, zero, zero.copy()
        if self.profile == QUINTIC:
            u = np.clip(t / self.t_switch, 0.0, 1.0)
            moving = (t > 0.0) & (t < self.t_switch)
            # powers as products: numpy's ``**`` is libm's pow for one time and a product for an array of
            # times, which differ in the last bit; products give the same bits here and in the C twin
            p = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
            dp = moving * 30.0 * (u * u) * ((1.0 - u) * (1.0 - u)) / self.t_switch
            ddp = moving * 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (self.t_switch * self.t_switch)
            return amp * p, amp * dp, amp * ddp
        # PAPER and SINUSOID: a sinusoid held from t_switch on
        omega = 2.0 * math.pi * self.frequency.reshape(amp.shape)
        phase = self.phase.reshape(amp.shape)
        moving = t < self.t_switch
        arg = omega * np.minimum(t, self.t_switch) + phase
        y = amp * np.sin(arg)
        dy = moving * amp * omega * np.cos(arg)
        ddy = moving * -amp * omega ** 2 * np.sin(arg)
        return y, dy, ddy
