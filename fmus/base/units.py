"""Units of the FMI variables: SI base unit exponents of a unit string, and the display unit of angles.

FMI 2.0 describes each unit by the exponents of its SI base units (``BaseUnit``); angles are shown in
degrees (``DisplayUnit``). Standard library only: the SSP writer uses it too.
"""
import math
import re
from typing import Dict, Optional

#: Exponents of the SI base units (FMI 2.0 BaseUnit attributes) of each unit symbol our slaves use.
_SYMBOL_EXPONENTS: Dict[str, Dict[str, int]] = {
    "1": {},
    "kg": {"kg": 1},
    "m": {"m": 1},
    "s": {"s": 1},
    "A": {"A": 1},
    "K": {"K": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "Hz": {"s": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "Pa": {"kg": 1, "m": -1, "s": -2},
}
_BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FACTOR = re.compile(r"^([A-Za-z]+|1)(-?\d+)?$")

DEGREES_PER_RADIAN = 180.0 / math.pi


def display_unit(unit: str) -> Optional[str]:
    """Name of the display unit in degrees of an angle unit (``rad`` -> ``deg``, ``rad/s2`` ->
    ``deg/s2``), whose value is DEGREES_PER_RADIAN times the value in `unit`; None for other units."""
    numerator, _, denominator = unit.partition("/")
    if numerator != "rad":
        return None
    return "deg" + (f"/{denominator}" if denominator else "")


def base_unit_exponents(unit: str) -> Dict[str, int]:
    """SI base unit exponents of a unit string in FMI/Modelica syntax, e.g. ``"N.m.s/rad"``.

    The syntax is factors joined by ``.``, optionally one ``/`` with further factors below it, each factor
    a symbol of `_SYMBOL_EXPONENTS` with an optional integer exponent (``rad/s2``, ``kg.m2``, ``1/s``).
    """
    numerator, slash, denominator = unit.partition("/")
    if not numerator or (slash and not denominator):
        raise ValueError(f"unit {unit!r} lacks a numerator or denominator")
    exponents: Dict[str, int] = {}
    for sign, part in ((1, numerator), (-1, denominator)):
        if not part:
            continue
        for factor in part.split("."):
            match = _FACTOR.match(factor)
            if match is None or match.group(1) not in _SYMBOL_EXPONENTS:
                raise ValueError(f"unknown unit factor {factor!r} in unit {unit!r}")
            power = sign * int(match.group(2) or 1)
            for base, exponent in _SYMBOL_EXPONENTS[match.group(1)].items():
                exponents[base] = exponents.get(base, 0) + power * exponent
    return {base: exponents[base] for base in _BASE_UNIT_ORDER if exponents.get(base, 0) != 0}
