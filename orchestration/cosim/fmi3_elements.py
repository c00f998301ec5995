"""An FMI 3.0 model description seen element by element, as the master sees FMI 2.0 ones.

The master, the system checks and the CSV name signals by scalar: ``plant.tau[1]``, ``plant.delta[2,4]``.
FMI 2.0 FMUs have exactly these variables; an FMI 3.0 FMU has the arrays ``tau`` and ``delta``, one value
reference each. `element_view` turns an FMI 3.0 description into an `ElementView`: a model description
whose variables are the arrays' elements, with FMI 2.0 structured names (1-based, row-major), FMI 2.0
type names (``Real`` for Float64, ``Integer`` for Int32, ``Boolean``), start values split per element
and their own value references, numbered from 0. `ElementView.elements` maps each one to its place
in the FMU: (array value reference, position in the array, array size); ``Fmu3Unit`` reads and
writes the arrays by it. The independent variable ``time`` and types other than these three are
left out, so a system of FMI 2.0 and FMI 3.0 FMUs is planned, connected and recorded alike.
"""
from __future__ import annotations

import itertools
from typing import Any, Dict, List, NamedTuple

import attrs
from attrs import define, field
from fmpy.model_description import ModelDescription, ModelVariable, Unknown

#: FMI 2.0 type name of each FMI 3.0 type an element can have.
ELEMENT_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean"}


class Element(NamedTuple):
    """Where an element lives in its FMI 3.0 FMU."""

    vr: int          # value reference of its array (or scalar) variable
    position: int    # position in the array's values, row-major
    size: int        # number of values of the array


@define(eq=False)
class ElementView(ModelDescription):
    """A model description of an FMI 3.0 FMU with its array variables split into elements."""

    #: element value reference -> its place in the FMU
    elements: Dict[int, Element] = field(factory=dict)
    #: the FMI 3.0 variables the elements come from, by value reference
    arrays: Dict[int, ModelVariable] = field(factory=dict)


def _element_names(variable: ModelVariable) -> List[str]:
    """FMI 2.0 structured names of the elements, in row-major order (the variable's name for a scalar)."""
    if not variable.shape:
        return [variable.name]
    return [f"{variable.name}[{','.join(str(i + 1) for i in index)}]"
            for index in itertools.product(*(range(n) for n in variable.shape))]


def start_values(variable: ModelVariable) -> List[str]:
    """The start values of an FMI 3.0 variable, one string per element (none without a start)."""
    return str(variable.start).split() if variable.start is not None else []


#: the Python type of the values of each FMI 3.0 type an element can have
VALUE_KINDS = {"Float64": float, "Int32": int, "Boolean": bool}


def parse_value(kind: type, text: str) -> Any:
    """A start value's text as a value of `kind` (``VALUE_KINDS``)."""
    return text.lower() in ("true", "1") if kind is bool else kind(float(text)) if kind is int else kind(text)


def start_images(view: ElementView) -> Dict[int, List[Any]]:
    """The start values of every settable array (parameters and inputs) of `view`, by the array's value
    reference: the image a host keeps of them, since FMI 3.0 sets an array whole."""
    return {vr: [parse_value(VALUE_KINDS[variable.type], text) for text in start_values(variable)]
            for vr, variable in view.arrays.items() if variable.causality in ("parameter", "input")}


def element_view(md: ModelDescription) -> ElementView:
    """`md` (FMI 3.0) with its variables split into elements (see the module docstring)."""
    variables: List[ModelVariable] = []
    elements: Dict[int, Element] = {}
    arrays: Dict[int, ModelVariable] = {}
    of_variable: Dict[int, List[ModelVariable]] = {}
    for variable in md.modelVariables:
        if variable.type not in ELEMENT_TYPES or variable.causality == "independent":
            continue
        names = _element_names(variable)
        starts = start_values(variable)
        arrays[variable.valueReference] = variable
        for position, name in enumerate(names):
            element = attrs.evolve(variable, name=name, type=ELEMENT_TYPES[variable.type], shape=(),
                                   dimensions=[], start=starts[position] if starts else None)
            element.valueReference = len(variables)
            elements[element.valueReference] = Element(variable.valueReference, position, len(names))
            of_variable.setdefault(variable.valueReference, []).append(element)
            variables.append(element)
    outputs = []
    for unknown in md.outputs:
        dependencies = None if unknown.dependencies is None else [
            element for known in unknown.dependencies for element in of_variable.get(known.valueReference, [])]
        outputs += [Unknown(variable=element, dependencies=dependencies)
                    for element in of_variable.get(unknown.variable.valueReference, [])]
    fields = {a.alias: getattr(md, a.name) for a in attrs.fields(ModelDescription)}
    fields.update(modelVariables=variables, outputs=outputs, initialUnknowns=[], derivatives=[])
    return ElementView(**fields, elements=elements, arrays=arrays)
