"""The paper's closed loop as one FMU (``ClosedLoop.fmu``), built on fmpy's container FMU.

`write_container_fmu` packs a scenario of `engines.scenarios` (trajectory, controller and
plant FMUs, their connections and start values) into one FMI 2.0 co-simulation FMU whose binary is
fmpy's ``container_fmu`` (``fmpy.container_fmu``, fmpy 0.3.32). ``fmpy simulate ClosedLoop.fmu``
runs the scenario. The FMU exposes

* outputs: the plant's y, y_dot, d, theta, y_tip, tip_x, tip_y, the controller's tau, e, W_norm,
  V_norm and the trajectory's y_d, y_d_dot, y_d_ddot (same names, units and descriptions);
* parameters (fixed, start = the scenario's value): the plant's m_p, J_p, damping and alpha, every
  parameter of the controller (its gains first), and any other variable the scenario sets
  (named ``instance.variable`` if its name is taken);
* ``time`` (independent, value reference 0).

Inside, the container steps all three FMUs from t with a fixed step, the scenario's communication
step rounded down to a power of two (see below), and then copies the connections, ordered so that
the controller's torque is read after its inputs are set (a Jacobi iteration: every FMU steps with
the inputs of t, and the torque at t + h follows from the plant and trajectory outputs at t + h).
The DefaultExperiment's stepSize (the communication step of ``fmpy simulate``) is a whole number
of fixed steps.

fmpy 0.3.32's container and FMI 2.0 FMUs, and what is done here about it:

* ``write_configuration`` writes the type of a connection as the modelDescription type (``Real``)
  where the binary only reads ``Float64`` (or ``Int32``): the connection types are rewritten;
* ``create_container_fmu`` writes the modelDescription with an empty ModelStructure (``fmpy
  validate`` fails), numbers the variables from value reference 0, which the binary reserves for
  the time (every output would read the variable before it), zips the archive into a file inside
  the directory it archives (a stray ``Container.zip`` in the FMU) and ships binaries for
  platforms the nested FMUs lack: it is not used; this module writes the modelDescription (with
  Outputs and InitialUnknowns, value references from 1, time at 0) and the archive itself;
* ``parallelDoStep`` steps the FMUs on several threads, which aborts the process with Python
  FMUs: it is off;
* the binary keeps its time as a sum of fixed steps and refuses a communication point that
  differs from that sum by more than about one rounding error, which a sum of steps like 1e-4
  does after a few hundred steps: the fixed step is a power of two (2^-14 s for 1e-4), whose sums
  are exact;
* it has no FMU state, does not implement fmi2SetDebugLogging (returns fmi2Error) and takes
  only communication steps that are whole numbers of its fixed step, so the FMU declares
  canGetAndSetFMUstate and canHandleVariableCommunicationStepSize false;
* a nested FMU's fmi2Discard (the paper's scenarios diverge with the paper's gains, and the plant or
  controller then discards its step with the reason in its log) reaches the host as fmi2Error;
  the log tells it apart: the nested FMU's message, then the container's line for the nested call,
  ``[plant] fmi2DoStep(currentCommunicationPoint=..., ...) -> fmi2Discard`` (with logging on:
  ``loggingOn`` at fmi2Instantiate). ``flexarm check`` counts such an fmi2Error as the nested
  FMU's discard (`cosim.stopped_by_discard`);
* after that fmi2Error, fmi2Reset resets the nested FMUs but not the container's own stepping: in
  the next run it steps them from the start time twice, which they refuse (instantiate anew instead).
"""
from __future__ import annotations

import copy
import json
import math
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Any, Dict, List, Tuple, Union
from xml.etree.ElementTree import Element, SubElement, fromstring, tostring

import fmpy
from fmpy import read_model_description
from fmpy.container_fmu import __version__ as CONTAINER_VERSION
from fmpy.container_fmu import write_configuration
from fmpy.container_fmu.config import Component, Configuration, Connection
from fmpy.model_description import ModelVariable

from flexarm.fmus.base.about import AUTHOR, LICENSE, PACKAGE_VERSION, generation_time
from flexarm.orchestration.cosim.system import SystemPlan, plan_system
from flexarm.orchestration.engines.scenarios import CONTROLLER, PLANT, TRAJECTORY, Scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.build import write_zip_entry

MODEL_NAME = "ClosedLoop"
MODEL_IDENTIFIER = "container_fmu"
BINARY = Path(fmpy.__file__).parent / "container_fmu" / "binaries" / "x86_64-linux" / "container_fmu.so"
EXPOSED_OUTPUTS = (
    (PLANT, ("y", "y_dot", "d", "theta", "y_tip", "tip_x", "tip_y")),
    (CONTROLLER, ("tau", "e", "W_norm", "V_norm")),
    (TRAJECTORY, ("y_d", "y_d_dot", "y_d_ddot")),
)
EXPOSED_PLANT_PARAMETERS = ("m_p", "J_p", "damping", "alpha")
#: The container binary's type names for the modelDescription's.
BINARY_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
LOG_CATEGORIES = {"logStatusError": "Errors of the container", "logFMICalls": "FMI calls of the nested FMUs",
                  "logNested": "Messages of the nested FMUs"}


def power_of_two_step(step: float) -> float:
    """The largest power of two not above `step`: sums of it are exact in binary floating point."""
    if not (math.isfinite(step) and step > 0):
        raise ConfigurationError(f"the step must be a positive number, not {step}")
    return 2.0 ** math.floor(math.log2(step))


def _base(name: str) -> str:
    return name.split("[", 1)[0]


def _exposed(plan: SystemPlan) -> Tuple[List[Tuple[str, ModelVariable]], List[Tuple[str, ModelVariable, Any]]]:
    """(outputs, parameters) of the container: [(instance, nested variable)] and
    [(instance, nested variable, start)], each in the order of the module docstring (a start value
    as the system plan holds it: text or a number)."""
    units = {u.name: u for u in plan.units}
    outputs = [(instance, v) for instance, bases in EXPOSED_OUTPUTS for base in bases
               for v in units[instance].description.modelVariables if v.causality == "output" and _base(v.name) == base]
    starts = {(u.name, v.name): value for u in plan.units for v, value in u.values}
    candidates = [(PLANT, v) for base in EXPOSED_PLANT_PARAMETERS for v in units[PLANT].description.modelVariables
                  if v.causality == "parameter" and _base(v.name) == base]
    candidates += [(CONTROLLER, v) for v in units[CONTROLLER].description.modelVariables if v.causality == "parameter"]
    taken = {(i, v.name) for i, v in candidates}
    candidates += [(u.name, v) for u in plan.units for v, _ in u.values if (u.name, v.name) not in taken]
    parameters = [(instance, v, starts.get((instance, v.name), v.start)) for instance, v in candidates]
    return outputs, parameters


def _exposed_names(outputs, parameters) -> List[str]:
    names, seen = [], {"time"}
    for instance, variable, *_ in [*outputs, *parameters]:
        name = variable.name if variable.name not in seen else f"{instance}.{variable.name}"
        seen.add(name)
        names.append(name)
    return names


def _nested_xml(plan: SystemPlan) -> Dict[str, Element]:
    result = {}
    for unit in plan.units:
        with zipfile.ZipFile(unit.path) as archive:
            result[unit.name] = fromstring(archive.read("modelDescription.xml"))
    return result


def _format_start(variable, value) -> str:
    if variable.type == "Real":
        return repr(float(value))
    if variable.type == "Boolean":
        return "true" if str(value).lower() in ("true", "1") else "false"
    return str(int(value))


def _model_description(scenario: Scenario, plan: SystemPlan, output_step: float) -> bytes:
    """The container's modelDescription.xml (see the module docstring)."""
    outputs, parameters = _exposed(plan)
    names = _exposed_names(outputs, parameters)
    nested = _nested_xml(plan)
    variables = Element("ModelVariables")
    SubElement(variables, "ScalarVariable", dict(name="time", valueReference="0", causality="independent",
                                                 variability="continuous", description="Simulation time"))
    SubElement(variables[0], "Real", dict(unit="s"))
    used_units = {"s"}
    exposed: List[Union[Tuple[str, ModelVariable], Tuple[str, ModelVariable, Any]]] = [*outputs, *parameters]
    for k, ((instance, variable, *start), name) in enumerate(zip(exposed, names)):
        is_output = not start
        attributes = dict(name=name, valueReference=str(k + 1),
                          description=f"{instance}: {variable.description}" if variable.description else instance,
                          causality="output" if is_output else "parameter",
                          variability=variable.variability if is_output else "fixed",
                          initial="calculated" if is_output else "exact")
        typed: Dict[str, str] = {}
        if variable.type == "Real" and variable.unit:
            typed["unit"] = variable.unit
            used_units.add(variable.unit)
            if variable.displayUnit:
                typed["displayUnit"] = variable.displayUnit
        for bound in ("min", "max"):
            if not is_output and getattr(variable, bound) is not None:
                typed[bound] = str(getattr(variable, bound))
        if not is_output:
            typed["start"] = _format_start(variable, start[0])
        SubElement(SubElement(variables, "ScalarVariable", attributes), variable.type, typed)

    guid = "{%s}" % uuid.uuid5(uuid.NAMESPACE_URL, MODEL_NAME + PACKAGE_VERSION + tostring(variables, "unicode"))
    root = Element("fmiModelDescription", dict(
        fmiVersion="2.0", modelName=MODEL_NAME, guid=guid,
        description=f"{scenario.name}: the closed loop of Fig. 1 of Tang, Sun, Sun, Hu (IJCAS 2006), NN tip "
                    f"control of a two-link flexible arm, as one FMU",
        author=AUTHOR, license=LICENSE, version=PACKAGE_VERSION,
        generationTool=f"flexarm-cosim {PACKAGE_VERSION} (fmpy {fmpy.__version__} container_fmu {CONTAINER_VERSION})",
        generationDateAndTime=generation_time(), variableNamingConvention="structured"))
    SubElement(root, "CoSimulation", dict(
        modelIdentifier=MODEL_IDENTIFIER, needsExecutionTool="true", canHandleVariableCommunicationStepSize="false",
        canInterpolateInputs="false", canBeInstantiatedOnlyOncePerProcess="false",
        canNotUseMemoryManagementFunctions="true", canGetAndSetFMUstate="false", canSerializeFMUstate="false"))
    unit_definitions = SubElement(root, "UnitDefinitions")
    known = {u.get("name"): u for tree in nested.values() for u in tree.iter("Unit")}
    for unit in sorted(used_units):
        unit_definitions.append(copy.deepcopy(known[unit]))
    categories = SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES.items():
        SubElement(categories, "Category", dict(name=name, description=text))
    SubElement(root, "DefaultExperiment", dict(startTime="0.0", stopTime=repr(scenario.stop_time),
                                               stepSize=repr(output_step)))
    root.append(variables)
    structure = SubElement(root, "ModelStructure")
    indices = [str(k + 2) for k in range(len(outputs))]          # index = position in ModelVariables, time first
    outputs_node, initial_node = SubElement(structure, "Outputs"), SubElement(structure, "InitialUnknowns")
    for index in indices:
        SubElement(outputs_node, "Unknown", dict(index=index, dependencies=""))   # the container has no inputs
        SubElement(initial_node, "Unknown", dict(index=index))
    return tostring(root, encoding="UTF-8", xml_declaration=True)


def _ordered_connections(plan: SystemPlan, connections) -> list:
    """Connections into the instances visited first (`SystemPlan.order`) first, so that a
    direct-feedthrough output is copied after the inputs it depends on."""
    rank = {plan.units[i].name: k for k, i in enumerate(plan.order)}
    return sorted(connections, key=lambda c: rank[c.target.instance])


def _configuration_json(scenario: Scenario, plan: SystemPlan, connections, md_path: Path, fixed_step: float) -> str:
    """resources/container.json through fmpy's write_configuration, connection types repaired."""
    md = read_model_description(str(md_path))
    md.coSimulation.fixedInternalStepSize = fixed_step
    components = {u.name: Component(u.name, Path(u.path), u.description) for u in plan.units}
    variables = {u.name: {v.name: v for v in u.description.modelVariables} for u in plan.units}
    container_variables = [v for v in md.modelVariables if v.causality != "independent"]
    outputs, parameters = _exposed(plan)
    mappings = {mine: [(components[instance], nested)]
                for mine, (instance, nested, *_) in zip(container_variables, [*outputs, *parameters])}
    links = [Connection(components[c.source.instance], [variables[c.source.instance][c.source.name]],
                        components[c.target.instance], [variables[c.target.instance][c.target.name]])
             for c in _ordered_connections(plan, connections)]
    configuration = Configuration(parallelDoStep=False, modelDescription=md, components=list(components.values()),
                                  connections=links, variableMappings=mappings)
    with tempfile.TemporaryDirectory(prefix="flexarm_container_") as work:
        path = Path(work) / "container.json"
        write_configuration(configuration, path)
        data = json.loads(path.read_text())
    for connection in data["connections"]:
        connection["variableType"] = BINARY_TYPES.get(connection["variableType"], connection["variableType"])
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def write_container_fmu(scenario: Scenario, fmus: Dict[str, Path], out: Path) -> Path:
    """Write `scenario` (`make_scenario`) with the FMU files `fmus` (model name -> path, `find_fmus`)
    as the closed-loop FMU `out` (fmpy's container); returns `out`."""
    spec = scenario.system(fmus)
    plan = plan_system(spec)
    fixed_step = power_of_two_step(scenario.step)
    interval = scenario.effective_output_interval() or scenario.step
    output_step = fixed_step * max(1, math.floor(interval / fixed_step + 1e-9))
    entries: Dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="flexarm_container_") as work:
        md_path = Path(work) / "modelDescription.xml"
        md_path.write_bytes(_model_description(scenario, plan, output_step))
        entries["modelDescription.xml"] = md_path.read_bytes()
        entries["resources/container.json"] = _configuration_json(scenario, plan, spec.connections, md_path,
                                                                  fixed_step).encode()
    for unit in plan.units:
        with zipfile.ZipFile(unit.path) as nested:
            for name in nested.namelist():
                if not name.endswith("/"):
                    entries[f"resources/{Path(unit.path).stem}/{name}"] = nested.read(name)
    entries[f"binaries/linux64/{MODEL_IDENTIFIER}.so"] = BINARY.read_bytes()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.name}.partial")
    with zipfile.ZipFile(partial, "w") as archive:
        for name in sorted(entries):
            write_zip_entry(archive, name, entries[name], executable="/binaries/" in f"/{name}")
    partial.replace(out)
    return out
