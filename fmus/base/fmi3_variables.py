"""The FMI 3.0 view of a slave's variables: one variable per declared (possibly array) variable.

FMI 2.0 has scalars only, so a declared array ``delta`` of shape (2, 4) is eight scalar variables
``delta[1,1]`` .. ``delta[2,4]`` (:mod:`.variables`). FMI 3.0 has arrays: ``delta`` is one Float64
variable with two ``<Dimension>`` elements, one value reference, and its values are passed in
row-major order, the order of the scalars. Value reference 0 is the independent variable
``time``; the declared variables follow from 1 in declaration order.
"""
from typing import Dict, List, NamedTuple, Sequence, Tuple

from .variables import ScalarVariableSpec, declared_shape

#: Value reference of the independent variable ``time``.
TIME_VR = 0
#: FMI 3.0 type element of each variable kind.
FMI3_TYPES: Dict[type, str] = {float: "Float64", int: "Int32", bool: "Boolean", str: "String"}


class Fmi3Variable(NamedTuple):
    """One FMI 3.0 variable: its value reference, shape (() for a scalar), first scalar and the FMI
    2.0 value references (positions in the slave's scalar list) of its elements in row-major order."""

    vr: int
    shape: Tuple[int, ...]
    spec: ScalarVariableSpec
    elements: Tuple[int, ...]

    @property
    def name(self) -> str:
        return self.spec.base

    @property
    def fmi_type(self) -> str:
        return FMI3_TYPES[self.spec.kind]

    @property
    def description(self) -> str:
        """The declared description, the index placeholders written as the index letters."""
        return self.spec.template.format(i="i", j="j", k="k") if self.shape else self.spec.description


def fmi3_variables(scalars: Sequence[ScalarVariableSpec]) -> List[Fmi3Variable]:
    """The FMI 3.0 variables of a slave's scalar variables (value reference = position), value
    references from 1 (0 is ``time``)."""
    groups: Dict[str, List[int]] = {}
    for position, spec in enumerate(scalars):
        groups.setdefault(spec.base, []).append(position)
    variables = []
    for vr, positions in enumerate(groups.values(), start=TIME_VR + 1):
        specs = [scalars[p] for p in positions]
        variables.append(Fmi3Variable(vr, declared_shape(specs), specs[0], tuple(positions)))
    return variables
