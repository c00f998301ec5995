"""The FMI 3.0 rules fmpy's validation leaves out, and the project's policy, on a modelDescription
(`fmi3_model_description_problems`; the ``fmi`` check of an FMI 3.0 FMU). The rules both versions
share are `fmi_rules`'; here is what FMI 3.0 writes differently: a variable is an element named
by its type (``Float64``, ``Int32``...) carrying its start value and unit itself, an array has
``Dimension`` children, and ModelStructure names variables by value reference.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import List

from flexarm.orchestration.interop.check.fmi_rules import (
    StructureForm,
    defined_units,
    header_problems,
    structure_problems,
    variable_problems,
)

#: The FMI 3.0 types with units that can be continuous.
FLOAT_TYPES = ("Float32", "Float64")
_FMI3_STRUCTURE = StructureForm("Output", "InitialUnknown", "valueReference", False)


def fmi3_model_description_problems(xml: bytes) -> List[str]:
    """FMI 3.0 rules fmpy's validation does not check, and the project's policy, on a modelDescription:

    * as `fmi_rules.model_description_problems` for FMI 2.0: the legal causality/variability/initial
      combinations (FMI 3.0 section 2.4.7.4, the same for the causalities the FMUs use) and start
      values, continuous only for Float32/Float64 (a variable of another type is discrete when its
      variability is not given), units and display units defined, descriptions, the generation
      attributes, the DefaultExperiment and canHandleVariableCommunicationStepSize;
    * an array's dimensions are fixed sizes (``start``, no structural parameter), and its start
      value, if any, has one value per element;
    * ModelStructure: an Output for every output, in the order of ModelVariables, whose dependencies
      are inputs, ascending, without repetition and matching dependenciesKind; an InitialUnknown for
      exactly the outputs with initial approx or calculated and the calculated parameters, with
      dependencies on knowns.
    """
    root = ET.fromstring(xml)
    problems = header_problems(root)
    if root.find("CoSimulation") is None:
        return problems
    units = defined_units(root)
    holder = root.find("ModelVariables")
    variables = list(holder) if holder is not None else []
    for variable in variables:
        problems += variable_problems(variable, variable, variable.tag, units, FLOAT_TYPES, "discrete")
        problems += _dimension_problems(variable)
    by_vr = {int(v.attrib["valueReference"]): v for v in variables}   # required by the schema
    return problems + structure_problems(root.find("ModelStructure"), by_vr, _FMI3_STRUCTURE)


def _dimension_problems(variable: ET.Element) -> List[str]:
    dimensions = variable.findall("Dimension")
    if not dimensions:
        return []
    name = variable.get("name")
    sizes = [d.get("start") for d in dimensions]
    if any(size is None for size in sizes):
        return [f"{name}: a Dimension without a fixed size (start)"]
    start = variable.get("start")
    elements = math.prod(int(size) for size in sizes if size is not None)
    if start is not None and len(start.split()) != elements:
        return [f"{name}: {len(start.split())} start values for {elements} elements"]
    return []
