"""The complete FMI 2.0 modelDescription.xml of a slave (pythonfmu's builder serialises the element),
and the parts the FMI 3.0 one (:mod:`.fmi3_model_description`) shares with it.

Unit definitions with base units and degree display units, the scalar variables with their start
values, the model structure with each output's direct input dependencies, the default experiment,
the log categories and the generation information. The GUID is derived from the model's name,
version, variables and structure, so an FMU rebuilt from the same sources keeps it.
"""
import uuid
from typing import Any, Dict, List, Mapping, Optional, Sequence, Set
from xml.etree.ElementTree import Element, SubElement, tostring

import numpy as np
from pythonfmu import __version__ as PYTHONFMU_VERSION

from .about import AUTHOR, LICENSE, PACKAGE_VERSION, generation_time
from .units import DEGREES_PER_RADIAN, base_unit_exponents, display_unit
from .variables import ScalarVariableSpec

#: modelDescription attribute of each key of a slave's ``default_experiment``.
_EXPERIMENT_ATTRIBUTES = dict(start_time="startTime", stop_time="stopTime", step_size="stepSize", tolerance="tolerance")


def model_description(model_name: str, description: str, scalars: Sequence[ScalarVariableSpec],
                      starts: Mapping[int, Any], log_categories: Mapping[str, str],
                      default_experiment: Optional[Mapping[str, float]]) -> Element:
    """The ``fmiModelDescription`` element of model `model_name` (class name = modelIdentifier)
    with variables `scalars` (value reference = position) and `starts` {value reference: start
    value} of the parameters and inputs."""
    variables = _model_variables(scalars, starts)
    structure = _model_structure(scalars)
    root = Element("fmiModelDescription", dict(
        fmiVersion="2.0", modelName=model_name, guid="{%s}" % model_token(model_name, variables, structure),
        **header_attributes(description, f"pythonfmu {PYTHONFMU_VERSION}")))
    SubElement(root, "CoSimulation", dict(
        modelIdentifier=model_name, needsExecutionTool="true",
        canHandleVariableCommunicationStepSize="true", canInterpolateInputs="false",
        canBeInstantiatedOnlyOncePerProcess="false", canNotUseMemoryManagementFunctions="true",
        canGetAndSetFMUstate="true", canSerializeFMUstate="true"))
    append_common_parts(root, scalars, log_categories, default_experiment)
    root.append(variables)
    root.append(structure)
    return root


def model_token(model_name: str, variables: Element, structure: Element) -> uuid.UUID:
    """The GUID (FMI 2.0) or instantiation token (FMI 3.0): a digest of name, version, variables
    and structure."""
    digest_source = model_name + PACKAGE_VERSION + tostring(variables, "unicode") + tostring(structure, "unicode")
    return uuid.uuid5(uuid.NAMESPACE_URL, digest_source)


def header_attributes(description: str, wrapper: str) -> Dict[str, str]:
    """The attributes of ``fmiModelDescription`` both versions share; `wrapper` names the Python FMU
    library the binary comes from."""
    return dict(description=description, author=AUTHOR, license=LICENSE, version=PACKAGE_VERSION,
                generationTool=f"flexarm-cosim {PACKAGE_VERSION} ({wrapper})",
                generationDateAndTime=generation_time(), variableNamingConvention="structured")


def append_common_parts(root: Element, scalars: Sequence[ScalarVariableSpec], log_categories: Mapping[str, str],
                        default_experiment: Optional[Mapping[str, float]], units: Sequence[str] = ()) -> None:
    """Unit definitions (of the variables' units and `units`), log categories and the default
    experiment, written alike in both versions."""
    root.append(_unit_definitions({spec.unit for spec in scalars if spec.unit} | set(units)))
    categories = SubElement(root, "LogCategories")
    for name, text in log_categories.items():
        SubElement(categories, "Category", dict(name=name, description=text))
    if default_experiment:
        SubElement(root, "DefaultExperiment", {_EXPERIMENT_ATTRIBUTES[key]: repr(float(value))
                                               for key, value in default_experiment.items()})


def format_value(value: Any) -> str:
    """A start value or bound as FMI XML writes it (Booleans as true/false, Reals exactly)."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))


def _unit_definitions(units: Set[str]) -> Element:
    node = Element("UnitDefinitions")
    for unit in sorted(units):
        exponents = base_unit_exponents(unit)
        unit_node = SubElement(node, "Unit", dict(name=unit))
        SubElement(unit_node, "BaseUnit", {base: str(power) for base, power in exponents.items()})
        shown = display_unit(unit)
        if shown:
            SubElement(unit_node, "DisplayUnit", dict(name=shown, factor=repr(DEGREES_PER_RADIAN)))
    return node


def unit_attributes(spec: ScalarVariableSpec) -> Dict[str, str]:
    """unit, displayUnit, min and max of a variable (the same attributes in both versions)."""
    typed = {}
    if spec.unit:
        typed["unit"] = spec.unit
        shown = display_unit(spec.unit)
        if shown:
            typed["displayUnit"] = shown
    if spec.minimum is not None:
        typed["min"] = format_value(spec.kind(spec.minimum))
    if spec.maximum is not None:
        typed["max"] = format_value(spec.kind(spec.maximum))
    return typed


def _model_variables(scalars: Sequence[ScalarVariableSpec], starts: Mapping[int, Any]) -> Element:
    node = Element("ModelVariables")
    for vr, spec in enumerate(scalars):
        attributes = dict(name=spec.name, valueReference=str(vr), description=spec.description,
                          causality=spec.causality, variability=spec.variability)
        if spec.initial:
            attributes["initial"] = spec.initial
        variable = SubElement(node, "ScalarVariable", attributes)
        typed = unit_attributes(spec)
        if spec.has_start:
            typed["start"] = format_value(starts[vr])
        SubElement(variable, spec.fmi_type, typed)
    return node


def _model_structure(scalars: Sequence[ScalarVariableSpec]) -> Element:
    """Outputs with their direct input dependencies; InitialUnknowns without a dependencies
    attribute, which FMI 2.0 defines as "depends on all knowns"."""
    node = Element("ModelStructure")
    inputs: Dict[str, List[int]] = {}
    for vr, spec in enumerate(scalars):
        if spec.causality == "input":
            inputs.setdefault(spec.base, []).append(vr + 1)
    outputs = [(vr + 1, spec) for vr, spec in enumerate(scalars) if spec.causality == "output"]
    if outputs:
        outputs_node = SubElement(node, "Outputs")
        for index, spec in outputs:
            unknown = [name for name in spec.depends_on if name not in inputs]
            if unknown:
                raise ValueError(f"{spec.name} depends on {unknown}, which are not inputs")
            dependencies = sorted(i for name in spec.depends_on for i in inputs[name])
            SubElement(outputs_node, "Unknown", dict(index=str(index), dependencies=" ".join(map(str, dependencies))))
    initial = [vr + 1 for vr, spec in enumerate(scalars) if spec.causality in ("output", "calculatedParameter")]
    if initial:
        initial_node = SubElement(node, "InitialUnknowns")
        for index in initial:
            SubElement(initial_node, "Unknown", dict(index=str(index)))
    return node
