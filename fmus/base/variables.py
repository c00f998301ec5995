"""Declaring variables: one call per (possibly array-valued) variable gives its FMI scalar variables.

An array variable ``delta`` of shape (2, 4) becomes the scalar variables ``delta[1,1]`` ..
``delta[2,4]`` (FMI 2.0 structured names, 1-based, C order), each with unit, bounds and description.
The declaration is checked against the FMI 2.0 rules (causality, variability, units, start values)
when it is made, so a slave with a bad declaration fails at construction, not in a host.
"""
import itertools
from dataclasses import dataclass
from typing import Any, Callable, Collection, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .units import base_unit_exponents
from .validation import value_problem

CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")

#: FMI 2.0 type element of each variable kind.
FMI_TYPES: Dict[type, str] = {float: "Real", int: "Integer", bool: "Boolean", str: "String"}

#: Computes an output element on demand from its (0-based) index.
Getter = Callable[[Tuple[int, ...]], Any]


@dataclass(frozen=True)
class ScalarVariableSpec:
    """One FMI scalar variable: element `index` of the declared array `base`, at position `flat` of the
    flattened (C-order) array, or the scalar attribute `base` (`index` () and `flat` None)."""

    name: str
    base: str
    index: Tuple[int, ...]
    causality: str
    variability: str
    kind: type
    unit: Optional[str]
    minimum: Optional[float]
    maximum: Optional[float]
    description: str
    depends_on: Tuple[str, ...]
    getter: Optional[Getter]
    flat: Optional[int]
    #: the declared description, ``{i}``, ``{j}``, ``{k}`` standing for the indices (FMI 3.0
    #: describes the whole array with it)
    template: str = ""

    @property
    def fmi_type(self) -> str:
        return FMI_TYPES[self.kind]

    @property
    def initial(self) -> Optional[str]:
        """FMI 2.0 ``initial`` attribute (none for inputs, whose start value is always exact)."""
        return {"parameter": "exact", "input": None}.get(self.causality, "calculated")

    @property
    def has_start(self) -> bool:
        return self.causality in ("parameter", "input")


def declared_shape(specs: Sequence[ScalarVariableSpec]) -> Tuple[int, ...]:
    """Shape of a declared variable from its scalar variables (() for a scalar)."""
    if specs[0].flat is None:
        return ()
    return tuple(max(spec.index[axis] for spec in specs) + 1 for axis in range(len(specs[0].index)))


def structured_name(base: str, index: Tuple[int, ...]) -> str:
    """FMI 2.0 structured name of element `index` (0-based) of variable `base`: ``base[i,j]``, 1-based."""
    return base if not index else f"{base}[{','.join(str(i + 1) for i in index)}]"


def declared_variability(name: str, causality: str, kind: type, variability: Optional[str]) -> str:
    """Default variability per causality, and the FMI 2.0 rules on explicit choices."""
    if causality in ("parameter", "calculatedParameter"):
        variability = variability or "fixed"
        allowed: Tuple[str, ...] = ("fixed", "tunable")
    else:
        default = "continuous" if kind is float else "discrete"
        variability = variability or default
        allowed = (default,)
    if variability not in allowed:
        raise ValueError(f"{name}: variability {variability!r} is not allowed for a {causality} here")
    return variability


def _check_declaration(name: str, causality: str, kind: type, unit: Optional[str], description: str,
                       depends_on: Sequence[str], getter: Optional[Getter], taken: Collection[str]) -> None:
    """ValueError for a declaration FMI 2.0 or this project does not allow (start values apart)."""
    if name in taken or not name.isidentifier():
        raise ValueError(f"variable name {name!r} is invalid or already declared")
    if causality not in CAUSALITIES:
        raise ValueError(f"{name}: causality must be one of {CAUSALITIES}, not {causality!r}")
    if kind not in (float, int, bool):
        raise ValueError(f"{name}: kind must be float, int or bool")
    if not description:
        raise ValueError(f"{name}: a description is required")
    if kind is float and not unit:
        raise ValueError(f"{name}: a unit is required for a Real variable (\"1\" if dimensionless)")
    if kind is not float and unit:
        raise ValueError(f"{name}: only Real variables carry a unit")
    if unit:
        base_unit_exponents(unit)
    if depends_on and causality != "output":
        raise ValueError(f"{name}: only outputs declare depends_on")
    if getter is not None and causality not in ("output", "local", "calculatedParameter"):
        raise ValueError(f"{name}: a getter is only allowed for computed variables")


def declare_scalars(name: str, causality: str, shape: Tuple[int, ...], kind: type, unit: Optional[str],
                    start: Any, minimum: Optional[float], maximum: Optional[float], description: str,
                    variability: Optional[str], depends_on: Sequence[str], getter: Optional[Getter],
                    taken: Collection[str]) -> Tuple[List[ScalarVariableSpec], Any]:
    """The scalar variables of one declared variable and its initial value (a Python scalar for
    shape (), else a numpy array); ValueError for a declaration FMI 2.0 or this project does not allow.

    `description` may use ``{i}``, ``{j}``, ``{k}`` for the 1-based indices; `taken` are the names
    already declared. See `slave.FlexarmSlave.declare` for the meaning of the other arguments.
    """
    _check_declaration(name, causality, kind, unit, description, depends_on, getter, taken)
    variability = declared_variability(name, causality, kind, variability)
    if (causality in ("parameter", "input")) != (start is not None):
        raise ValueError(f"{name}: a start value is required for parameters and inputs "
                         f"and not allowed otherwise")
    dtype = {float: float, int: np.int64, bool: bool}[kind]
    initial_values = np.broadcast_to(np.asarray(0 if start is None else start, dtype=dtype), shape)
    scalars = []
    for flat, index in enumerate(itertools.product(*(range(n) for n in shape))):
        try:
            text = description.format(**dict(zip("ijk", (i + 1 for i in index))))
        except (KeyError, IndexError) as error:
            raise ValueError(f"{name}: description placeholder {error} does not match shape {shape}")
        spec = ScalarVariableSpec(
            name=structured_name(name, index), base=name, index=index, causality=causality,
            variability=variability, kind=kind, unit=unit, minimum=minimum, maximum=maximum,
            description=text, depends_on=tuple(depends_on), getter=getter, flat=flat if shape else None,
            template=description)
        if start is not None:
            problem = value_problem(kind, minimum, maximum, initial_values[index])
            if problem:
                raise ValueError(f"start value of {spec.name}: {problem}")
        scalars.append(spec)
    value = kind(initial_values[()]) if shape == () else initial_values.copy()
    return scalars, value
