"""The complete FMI 3.0 modelDescription.xml of a slave (:mod:`.fmi3_slave`).

The same model as the FMI 2.0 description (:mod:`.model_description`, whose unit definitions, log
categories, default experiment and generation information it shares), in FMI 3.0 form: one
``Float64``, ``Int32`` or ``Boolean`` variable per declared variable, an array with one
``<Dimension>`` per axis and its start values in row-major order (:mod:`.fmi3_variables`), the
independent variable ``time`` at value reference 0, and a ``<ModelStructure>`` whose outputs list
the value references of the inputs they depend on directly. The instantiation token is derived
like the FMI 2.0 GUID, from the model's name, version, variables and structure.

The co-simulation capabilities declared: variable communication steps, FMU state get/set and
serialization, early return from fmi3DoStep where the model does it (the plant); not declared:
event mode, clocks, intermediate updates, directional derivatives (see the FMU interface
documentation for why).
"""
from typing import Any, Dict, List, Mapping, Optional, Sequence
from xml.etree.ElementTree import Element, SubElement

from pythonfmu3 import __version__ as PYTHONFMU3_VERSION

from .fmi3_variables import TIME_VR, Fmi3Variable, fmi3_variables
from .model_description import append_common_parts, format_value, header_attributes, model_token, unit_attributes
from .variables import ScalarVariableSpec


def fmi3_model_description(model_name: str, description: str, scalars: Sequence[ScalarVariableSpec],
                           starts: Mapping[int, Any], log_categories: Mapping[str, str],
                           default_experiment: Optional[Mapping[str, float]],
                           might_return_early: bool = False) -> Element:
    """The FMI 3.0 ``fmiModelDescription`` element of model `model_name` (class name =
    modelIdentifier) with the variables of `scalars` (FMI 2.0 value reference = position) and
    `starts` {FMI 2.0 value reference: start value} of the parameters and inputs;
    `might_return_early`: the model may return early from fmi3DoStep."""
    variables = fmi3_variables(scalars)
    variables_node = _model_variables(variables, starts)
    structure = _model_structure(variables)
    root = Element("fmiModelDescription", dict(
        fmiVersion="3.0", modelName=model_name,
        instantiationToken="{%s}" % model_token(model_name, variables_node, structure),
        **header_attributes(description, f"pythonfmu3 {PYTHONFMU3_VERSION}")))
    SubElement(root, "CoSimulation", dict(
        modelIdentifier=model_name, needsExecutionTool="true", canBeInstantiatedOnlyOncePerProcess="false",
        canGetAndSetFMUState="true", canSerializeFMUState="true", providesDirectionalDerivatives="false",
        canHandleVariableCommunicationStepSize="true", maxOutputDerivativeOrder="0",
        providesIntermediateUpdate="false",
        mightReturnEarlyFromDoStep="true" if might_return_early else "false",
        canReturnEarlyAfterIntermediateUpdate="false", hasEventMode="false"))
    append_common_parts(root, scalars, log_categories, default_experiment, units=["s"])   # the unit of time
    root.append(variables_node)
    root.append(structure)
    return root


def _model_variables(variables: Sequence[Fmi3Variable], starts: Mapping[int, Any]) -> Element:
    node = Element("ModelVariables")
    SubElement(node, "Float64", dict(name="time", valueReference=str(TIME_VR), causality="independent",
                                     variability="continuous", description="Simulation time", unit="s"))
    for variable in variables:
        spec = variable.spec
        attributes = dict(name=variable.name, valueReference=str(variable.vr), description=variable.description,
                          causality=spec.causality, variability=spec.variability)
        if spec.initial:
            attributes["initial"] = spec.initial
        attributes.update(unit_attributes(spec))
        if spec.has_start:
            attributes["start"] = " ".join(format_value(starts[position]) for position in variable.elements)
        element = SubElement(node, variable.fmi_type, attributes)
        for size in variable.shape:
            SubElement(element, "Dimension", dict(start=str(size)))
    return node


def _model_structure(variables: Sequence[Fmi3Variable]) -> Element:
    """Outputs with the value references of the inputs they depend on directly; initial unknowns
    (outputs, calculated parameters) without a dependencies attribute: on all knowns."""
    node = Element("ModelStructure")
    inputs = {variable.name: variable.vr for variable in variables if variable.spec.causality == "input"}
    for variable in variables:
        if variable.spec.causality == "output":
            unknown = [name for name in variable.spec.depends_on if name not in inputs]
            if unknown:
                raise ValueError(f"{variable.name} depends on {unknown}, which are not inputs")
            dependencies: List[int] = sorted(inputs[name] for name in variable.spec.depends_on)
            attributes: Dict[str, str] = dict(valueReference=str(variable.vr),
                                              dependencies=" ".join(map(str, dependencies)))
            if dependencies:
                attributes["dependenciesKind"] = " ".join(["dependent"] * len(dependencies))
            SubElement(node, "Output", attributes)
    for variable in variables:
        if variable.spec.causality in ("output", "calculatedParameter"):
            SubElement(node, "InitialUnknown", dict(valueReference=str(variable.vr)))
    return node


