"""Checks of the values a host sets (and of declared start values), and the error a caller's mistake raises.

Every value is checked before anything changes: finite, inside [min, max], integral (32 bits) for
Integer variables, 0 or 1 for Booleans. The state-dependent rules (fixed parameters after
initialization, nothing after fmi2Terminate) are the slave's (``slave.FlexarmSlave._set``).
"""
import math
from typing import Any, Optional, Sequence


class FmuInputError(ValueError):
    """An error made by the caller of the FMU (bad value, call out of order); the instance stays usable."""


def value_problem(kind: type, minimum: Optional[float], maximum: Optional[float], value: Any) -> Optional[str]:
    """Why `value` is not a legal value of a variable of `kind` (float, int or bool) with bounds
    [`minimum`, `maximum`] (None: unbounded), or None."""
    if kind is bool:
        return None if value in (0, 1) else f"{value!r} is not a Boolean"
    try:
        number = float(value)
    except (TypeError, ValueError):
        return f"{value!r} is not a number"
    if not math.isfinite(number):
        return f"{value!r} is not finite"
    if kind is int and not (number.is_integer() and -2**31 <= number < 2**31):
        return f"{value!r} is not a 32-bit integer"
    if (minimum is not None and number < minimum) or (maximum is not None and number > maximum):
        return f"{value!r} is outside [{minimum}, {maximum}]"
    return None


def finite_within(values: Sequence[Any], lows: Sequence[float], highs: Sequence[float]) -> bool:
    """Whether every value is a finite number inside its bounds: the quick test of Real values
    (`value_problem`, the complete one, also says why not)."""
    try:
        for value, low, high in zip(values, lows, highs):
            if not low <= value <= high or value - value != 0.0:
                return False
    except TypeError:
        return False
    return True
