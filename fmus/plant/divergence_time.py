"""Where inside a communication step the arm leaves the model's range: the time of an FMI 3.0 early return.

The plant declares a state diverged when it is not finite or a tip deflection ratio |d_i| / l_i
exceeds ``divergence_ratio`` (`ArmModel.divergence`), and checks that at the end of a step. When
the step from t by h ends diverged and the host allowed early return, the plant stops at the time
t* where the arm reaches that limit instead: `last_valid_duration` bisects the step's duration,
each trial integrating the same equations (eq. (1), torque held) from the state at t over the
trial's duration, until the last valid duration s_lo and the first diverged one s_hi are at most
`LOCATION_ACCURACY` apart; the plant then takes the step of duration s_lo, so t* = t + s_lo lies
within that accuracy below the crossing of the integrated trajectory (whose own error is the
integrator's tolerance). If the ratio crosses the limit more than once in one step, the bisection
finds one of the crossings.
"""
from typing import Callable

#: Bound on s_hi - s_lo of the bisection, in seconds.
LOCATION_ACCURACY = 1e-9


def last_valid_duration(valid: Callable[[float], bool], h: float, accuracy: float = LOCATION_ACCURACY) -> float:
    """The largest duration s_lo in [0, h) the bisection finds with ``valid(s_lo)``, given that the
    step's start is valid and ``valid(h)`` is false; within `accuracy` of a diverged duration."""
    lo, hi = 0.0, h
    while hi - lo > accuracy:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:   # no double between them: as close as time can be told
            break
        if valid(mid):
            lo = mid
        else:
            hi = mid
    return lo
