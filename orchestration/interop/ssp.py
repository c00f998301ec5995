"""The paper's closed loop as an SSP 1.0 package, and SSP packages as systems of the orchestrator.

`write_ssp` packs a scenario of `engines.scenarios` (its instances, connections and start
values) into ``FILE.ssp``: a zip archive with ``SystemStructure.ssd`` and the three FMUs under
``resources/``. The SSD holds

* one Component per instance, with a Connector for every input it is fed and every output the
  orchestrator records for the scenario (type and unit of the FMU variable);
* the scenario's Connections;
* the scenario's start values as an inline ParameterSet in each Component's ParameterBindings;
* the units of the connectors and start values;
* OpenModelica's vendor annotation ``org.openmodelica`` on the System: OMSimulator takes the kind
  of system (weakly coupled co-simulation) and its fixed-step master with the scenario's step from
  it, and cannot create the system without it;
* the DefaultExperiment (start and stop time), with our annotation ``org.flexarm-cosim.scenario``
  (case, controller, alpha, master algorithm, step and output interval, which SSP 1.0 has no
  element for) in its Annotations.

Vendor annotations are SSP 1.0's place for what the standard does not cover; every other tool
ignores them. What OMSimulator (3.0) accepts, from its SSD import: directly under the root only
System, Enumerations, Units and DefaultExperiment (packages written before held the scenario
annotation there, which makes it refuse the whole file; `read_ssp_system` still reads them); in an
Annotations element only the first Annotation (so ``org.openmodelica`` comes first); element names
by their literal prefixes (``ssd:``, ``ssc:``, ``oms:``); and model names that are identifiers
(``[a-zA-Z][a-zA-Z0-9_]*``), so the SSD's name is the scenario's name with ``.`` as ``_``.

`read_ssp_system` reads such a package (or any SSP 1.0 package of FMI 2.0 or 3.0 co-simulation
components in one flat system) back into the orchestrator's `system.SystemSpec`, so that the
orchestrator can run it (``flexarm run --ssp FILE.ssp``).

With FMI 3.0 components (``flexarm export-ssp --fmi-version 3``) the package is written the same way:
the connectors and start values are named by element as the orchestrator sees an FMI 3.0 FMU
(``tau[1]`` for the first element of the array ``tau``, `cosim.fmi3_elements`), since SSP 1.0 has
no array connectors. The orchestrator runs such a package; fmpy's SSP simulation and other SSP 1.0
tools need not (fmpy takes FMI 1.0 and 2.0 components only, `simulate_with_fmpy` says so).

fmpy 0.3.32 simulates an SSP with ``fmpy.ssp.simulation.simulate_ssp``; `simulate_with_fmpy`
calls it the way it needs to be called. Its limits:

* fixed-step Jacobi: every component steps from t with the inputs it was given at the previous
  step, then all connections are copied; a direct-feedthrough output (the controller's torque) is
  therefore computed from the inputs of the step start, one step later than in the orchestrator;
* every connector starts at 0.0: the first step runs with all inputs 0, not with the outputs
  after initialization (the desired angle of link 2 starts at cos 0 = 1, but the controller sees
  0 during the first step);
* ParameterBindings in the SSD are read but never applied: start values reach the FMUs only
  through the ``parameter_set`` argument (names ``instance.variable``), which `simulate_with_fmpy`
  builds from the bindings; a Boolean parameter is set true whatever its value;
* the DefaultExperiment and any step size in the SSD are ignored (stop time 1 s and 100 steps
  unless given);
* the time loop adds the step to the time (``time += step``), so the number of steps may be one
  more than stop / step; each result row is labelled with the time *before* its step while it
  holds the outputs *after* it: row t_k holds the values at t_k + h;
* transformations on connections are ignored (fmpy looks for them in the ssd namespace, the
  schema puts them in ssc);
* an input connector without a connection breaks the simulation; output connectors are read with
  one fmi2GetReal call each per step, so every recorded signal costs time;
* it instantiates the FMUs with fmpy's default callbacks, which print the messages, does not say
  which component's step failed nor when, treats fmi2Discard like an error, and leaves the FMUs
  instantiated and extracted when a call fails: `simulate_with_fmpy` records the messages, the step
  in progress and the first non-finite output in an `FmpyRunLog` if given one, and frees the FMUs of a
  failed run and removes what fmpy extracted.
"""
from __future__ import annotations

import io
import math
import shutil
import types
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple
from xml.etree.ElementTree import Element, SubElement, fromstring, register_namespace, tostring

from fmpy.fmi2 import FMU2Slave
from fmpy.model_description import ModelVariable
from fmpy.ssp import simulation as fmpy_ssp
from fmpy.ssp.ssd import Component, Parameter, ParameterSet, read_ssd

from flexarm.fmus.base.about import AUTHOR, LICENSE, PACKAGE_VERSION
from flexarm.fmus.base.units import base_unit_exponents
from flexarm.orchestration.cosim.fmu_log_callbacks import InstanceCallbacks
from flexarm.orchestration.cosim.system import Connection, SystemPlan, SystemSpec, VariableRef, plan_system
from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.build import write_zip_entry

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "fx": "urn:flexarm-cosim:ssp:1",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
for _prefix, _uri in NS.items():
    register_namespace(_prefix, _uri)

SSD_NAME = "SystemStructure.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
SCENARIO_ANNOTATION = "org.flexarm-cosim.scenario"
OPENMODELICA_ANNOTATION = "org.openmodelica"
#: OMSimulator's fixed-step master, and the tolerances its own exports give it (its defaults; that
#: master does not use them)
OMS_MASTER = "oms-ma"
OMS_TOLERANCES = {"absoluteTolerance": "0.0001", "relativeTolerance": "0.0001"}
SYSTEM_NAME = "ClosedLoop"


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


@dataclass
class SspSystem:
    """An SSP package read for the orchestrator: the system and the run settings stored with it."""

    spec: SystemSpec
    stop_time: Optional[float]
    step: Optional[float] = None
    master: Optional[str] = None
    output_interval: Optional[float] = None
    scenario: Dict[str, str] = field(default_factory=dict)   # case, controller, alpha when written here


# ------------------------------------------------------------------------------------------ writing
def write_ssp(scenario: Scenario, fmus: Dict[str, Path], out: Path) -> Path:
    """Write `scenario` (`make_scenario`) with the FMU files `fmus` (model name -> path, `find_fmus`)
    as the SSP 1.0 package `out`; returns `out`."""
    plan = plan_system(scenario.system(fmus))
    root = Element(_q("ssd", "SystemStructureDescription"), dict(
        version="1.0", name=scenario.name.replace(".", "_"), description=f"{scenario.name}: the closed loop of "
        "Fig. 1 of Tang, Sun, Sun, Hu (IJCAS 2006), NN tip control of a two-link flexible arm",
        author=AUTHOR, license=LICENSE, fileversion=PACKAGE_VERSION,
        generationTool=f"flexarm-cosim {PACKAGE_VERSION}"))
    system = SubElement(root, _q("ssd", "System"), dict(name=SYSTEM_NAME))
    elements = SubElement(system, _q("ssd", "Elements"))
    for unit in plan.units:
        _component_xml(elements, unit, scenario)
    connections = SubElement(system, _q("ssd", "Connections"))
    for connection in scenario.system(fmus).connections:
        SubElement(connections, _q("ssd", "Connection"), dict(
            startElement=connection.source.instance, startConnector=connection.source.name,
            endElement=connection.target.instance, endConnector=connection.target.name))
    information = SubElement(_annotation_xml(system, OPENMODELICA_ANNOTATION, _q("oms", "Annotations")),
                             _q("oms", "SimulationInformation"))
    SubElement(information, _q("oms", "FixedStepMaster"),
               {"description": OMS_MASTER, "stepSize": repr(scenario.step), **OMS_TOLERANCES})
    root.append(_units_xml(plan))
    experiment = SubElement(root, _q("ssd", "DefaultExperiment"), dict(
        startTime=repr(plan.start_time), stopTime=repr(scenario.stop_time)))
    settings = dict(case=str(scenario.case), controller=scenario.controller, alpha=repr(scenario.alpha),
                    master=scenario.master, stepSize=repr(scenario.step))
    if scenario.effective_output_interval() is not None:
        settings["outputInterval"] = repr(scenario.effective_output_interval())
    _annotation_xml(experiment, SCENARIO_ANNOTATION, _q("fx", "Scenario"), settings)

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    entries = {SSD_NAME: tostring(root, encoding="UTF-8", xml_declaration=True)}
    for unit in plan.units:
        entries[_source(unit.path)] = Path(unit.path).read_bytes()
    partial = out.with_name(f".{out.name}.partial")
    with zipfile.ZipFile(partial, "w") as archive:
        for name in sorted(entries):
            write_zip_entry(archive, name, entries[name])
    partial.replace(out)
    return out


def _annotation_xml(parent: Element, kind: str, tag: str, attributes: Optional[Dict[str, str]] = None) -> Element:
    """The element `tag` of a new ``ssd:Annotations/ssc:Annotation`` of type `kind` in `parent`."""
    annotation = SubElement(SubElement(parent, _q("ssd", "Annotations")), _q("ssc", "Annotation"), dict(type=kind))
    return SubElement(annotation, tag, attributes or {})


def _source(fmu: Path) -> str:
    return f"resources/{Path(fmu).name}"


def _component_xml(parent: Element, unit, scenario: Scenario) -> None:
    component = SubElement(parent, _q("ssd", "Component"), dict(
        name=unit.name, type=FMU_TYPE, source=_source(unit.path), description=unit.description.description or ""))
    connectors = SubElement(component, _q("ssd", "Connectors"))
    for variable, _ in unit.inputs:
        _connector_xml(connectors, variable)
    for variable in unit.outputs:
        _connector_xml(connectors, variable)
    if unit.values:
        bindings = SubElement(component, _q("ssd", "ParameterBindings"))
        values = SubElement(SubElement(bindings, _q("ssd", "ParameterBinding")), _q("ssd", "ParameterValues"))
        parameter_set = SubElement(values, _q("ssv", "ParameterSet"),
                                   dict(version="1.0", name=f"{scenario.name}.{unit.name}"))
        parameters = SubElement(parameter_set, _q("ssv", "Parameters"))
        for variable, value in unit.values:
            parameter = SubElement(parameters, _q("ssv", "Parameter"), dict(name=variable.name))
            SubElement(parameter, _q("ssv", variable.type), _typed_value(variable, value))


def _connector_xml(parent: Element, variable: ModelVariable) -> None:
    connector = SubElement(parent, _q("ssd", "Connector"), dict(name=variable.name, kind=variable.causality))
    SubElement(connector, _q("ssc", variable.type), dict(unit=variable.unit) if variable.unit else {})


def _typed_value(variable: ModelVariable, value) -> Dict[str, str]:
    if variable.type == "Real":
        return dict(value=repr(float(value)), **(dict(unit=variable.unit) if variable.unit else {}))
    if variable.type == "Boolean":
        return dict(value="true" if value else "false")
    return dict(value=str(int(value)))


def _units_xml(plan: SystemPlan) -> Element:
    """ssd:Units: every unit of a connector or start value, with its SI base-unit exponents (SSP 1.0:
    a ``unit`` attribute names a unit of the enclosing file's Units)."""
    variables = [v for u in plan.units for v in [*(i for i, _ in u.inputs), *u.outputs, *(p for p, _ in u.values)]]
    names = sorted({v.unit for v in variables if v.unit})
    units = Element(_q("ssd", "Units"))
    for name in names:
        unit = SubElement(units, _q("ssc", "Unit"), dict(name=name))
        SubElement(unit, _q("ssc", "BaseUnit"), {k: str(v) for k, v in base_unit_exponents(name).items()})
    return units


# ------------------------------------------------------------------------------------------ reading
def _read(ssp: Path):
    ssp = Path(ssp)
    if not ssp.is_file():
        raise ConfigurationError(f"SSP file not found: {ssp}")
    try:
        ssd = read_ssd(str(ssp))
    except Exception as error:     # not a zip, no SystemStructure.ssd, schema violations
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigurationError(f"{ssp} is not a readable SSP 1.0 package: {first}") from None
    components = []
    for element in ssd.system.elements:
        if not isinstance(element, Component):
            raise ConfigurationError(f"{ssp}: only a flat system of components is supported, "
                                     f"not {type(element).__name__} '{element.name}'")
        if element.type not in (None, FMU_TYPE):
            raise ConfigurationError(f"{ssp}: component '{element.name}' is a {element.type}, not an FMU")
        components.append(element)
    for connection in ssd.system.connections:
        if connection.startElement is None or connection.endElement is None:
            raise ConfigurationError(f"{ssp}: connections to the system's own connectors are not supported")
    # fmpy looks for transformations in the wrong namespace and never finds one: look here
    with zipfile.ZipFile(ssp) as archive:
        root = fromstring(archive.read(SSD_NAME))
    for connection in root.iter(_q("ssd", "Connection")):
        if any(child.tag.endswith("Transformation") for child in connection):
            raise ConfigurationError(f"{ssp}: the connection to {connection.get('endElement')}."
                                     f"{connection.get('endConnector')} has a transformation, which is not supported")
    return ssd, components


def _parameters(component: Component) -> List[Parameter]:
    parameters = []
    for binding in component.parameterBindings:
        if binding.prefix or binding.parameterMapping:
            raise ConfigurationError(f"component '{component.name}': parameter bindings with a prefix or a "
                                     f"parameter mapping are not supported")
        for parameter_set in binding.parameterValues:
            parameters += parameter_set.parameters
    return parameters


def fmpy_parameter_set(ssp: Path) -> ParameterSet:
    """The start values of the SSD's ParameterBindings as the one ParameterSet ``simulate_ssp`` applies
    (names ``instance.variable``)."""
    _, components = _read(ssp)
    return ParameterSet(name="bindings", parameters=[
        Parameter(name=f"{c.name}.{p.name}", type=p.type, value=p.value, unit=p.unit)
        for c in components for p in _parameters(c)])


@dataclass
class _StoredSettings:
    start_time: float
    stop_time: Optional[float]
    scenario: Dict[str, str]      # the attributes of the scenario annotation


def _stored_settings(ssp: Path) -> _StoredSettings:
    """The DefaultExperiment's start and stop time (0 and None when absent) and the scenario
    annotation: in the DefaultExperiment's Annotations, or directly under the root in packages
    written before it moved (see the module docstring)."""
    with zipfile.ZipFile(ssp) as archive:
        root = fromstring(archive.read(SSD_NAME))
    experiment = root.find(_q("ssd", "DefaultExperiment"))
    times = experiment.attrib if experiment is not None else {}
    stop = float(times["stopTime"]) if "stopTime" in times else None
    places = (f"{_q('ssd', 'DefaultExperiment')}/{_q('ssd', 'Annotations')}", _q("ssd", "Annotations"))
    found = (annotation.find(_q("fx", "Scenario")) for place in places
             for annotation in root.iterfind(f"{place}/{_q('ssc', 'Annotation')}")
             if annotation.get("type") == SCENARIO_ANNOTATION)
    scenario = next((dict(node.attrib) for node in found if node is not None), {})
    return _StoredSettings(float(times.get("startTime", 0.0)), stop, scenario)


def read_ssp_system(ssp: Path, unzip_dir: Path) -> SspSystem:
    """The SSP package `ssp` as a system of the orchestrator; its FMUs are extracted into `unzip_dir`,
    which must outlive the run.

    Instances: the components (FMU at their ``source``); connections: the SSD's; start values: the
    ParameterBindings; recorded: every output connector. Raises ConfigurationError for what the
    orchestrator cannot run (nested systems, transformations, parameter mappings).
    """
    ssp = Path(ssp)
    ssd, components = _read(ssp)
    unzip_dir = Path(unzip_dir)
    with zipfile.ZipFile(ssp) as archive:
        archive.extractall(unzip_dir)
    instances = {}
    for component in components:
        path = (unzip_dir / component.source).resolve()
        if unzip_dir.resolve() not in path.parents or not path.is_file():
            raise ConfigurationError(f"{ssp}: component '{component.name}' refers to {component.source}, "
                                     f"which is not a file in the package")
        instances[component.name] = path
    spec = SystemSpec(
        instances=instances,
        connections=[Connection(VariableRef(c.startElement, c.startConnector),
                                VariableRef(c.endElement, c.endConnector)) for c in ssd.system.connections],
        values={VariableRef(c.name, p.name): p.value for c in components for p in _parameters(c)},
        record=[VariableRef(c.name, k.name) for c in components for k in c.connectors if k.kind == "output"])
    stored = _stored_settings(ssp)
    spec.start_time, settings = stored.start_time, stored.scenario
    return SspSystem(spec=spec, stop_time=stored.stop_time,
                     step=float(settings["stepSize"]) if "stepSize" in settings else None,
                     master=settings.get("master"),
                     output_interval=float(settings["outputInterval"]) if "outputInterval" in settings else None,
                     scenario={key: settings[key] for key in ("case", "controller", "alpha") if key in settings})


@dataclass
class FmpyRunLog:
    """What `simulate_with_fmpy` saw of ``simulate_ssp``'s run that fmpy does not report."""

    #: (component, status, message) of every message the FMUs logged
    messages: List[Tuple[str, int, str]] = field(default_factory=list)
    #: the component whose step runs (or ran last), the communication point of that step, and the
    #: number of messages when it began
    component: Optional[str] = None
    time: Optional[float] = None
    step_start: int = 0
    #: "component.connector = value at t = ..." of the first non-finite output after a step
    non_finite: Optional[str] = None

    def step_messages(self) -> List[Tuple[int, str]]:
        """(status, message) of what the stepping component logged during its step."""
        return [(status, text) for name, status, text in self.messages[self.step_start:] if name == self.component]

    def record(self, environment, instance_name: bytes, status: int, category: bytes, message: bytes) -> None:
        self.messages.append((instance_name.decode(), status, message.decode()))

    def step_began(self, component, time: float) -> None:
        self.component, self.time, self.step_start = component.name, time, len(self.messages)

    def step_ended(self, component, time: float) -> None:
        if self.non_finite is None:
            self.non_finite = next((f"{component.name}.{c.name} = {c.value!r} at t = {time:g} s"
                                    for c in component.connectors if c.kind == "output"
                                    and isinstance(c.value, float) and not math.isfinite(c.value)), None)


def _call_local(function, **names):
    """A copy of fmpy's `function` (its own code) that finds `names` instead of its module's globals of
    those names: the hooks of one call, while fmpy's module stays untouched for every other caller in
    the process, other threads included."""
    return types.FunctionType(function.__code__, {**function.__globals__, **names}, function.__name__,
                              function.__defaults__, function.__closure__)


def _slave_logging_to(run_log: FmpyRunLog) -> type:
    """fmpy's FMU2Slave whose instances log into `run_log` instead of through fmpy's default callbacks."""
    callbacks = InstanceCallbacks(run_log.record)

    class FMU2SlaveLoggingToRunLog(FMU2Slave):    # fmpy loads the FMI functions by the class name's prefix
        routed = callbacks                          # alive as long as the class and its instances

        def instantiate(self, visible=False, callbacks=None, loggingOn=False):
            super().instantiate(visible=visible, callbacks=self.routed.functions if callbacks is None else callbacks,
                                loggingOn=loggingOn)

    return FMU2SlaveLoggingToRunLog


def component_fmi_versions(ssp: Path) -> Dict[str, str]:
    """The fmiVersion of every FMU in the package, by its path in the package."""
    versions = {}
    with zipfile.ZipFile(ssp) as archive:
        for name in archive.namelist():
            if name.lower().endswith(".fmu"):
                with zipfile.ZipFile(io.BytesIO(archive.read(name))) as fmu:
                    versions[name] = fromstring(fmu.read("modelDescription.xml")).get("fmiVersion", "")
    return versions


def fmpy_cannot_simulate(ssp: Path) -> Optional[str]:
    """Why ``simulate_ssp`` cannot run the package (an FMU of FMI 3.0 or later), or None."""
    newer = sorted(name for name, version in component_fmi_versions(ssp).items() if not version.startswith(("1.", "2.")))
    if newer:
        return (f"fmpy's SSP simulation takes FMI 1.0 and 2.0 components only, not the FMI 3.0 "
                f"{', '.join(Path(name).name for name in newer)} (flexarm run --ssp runs them)")
    return None


def simulate_with_fmpy(ssp: Path, stop_time: Optional[float] = None, step: Optional[float] = None,
                       run_log: Optional[FmpyRunLog] = None):
    """``fmpy.ssp.simulation.simulate_ssp`` with the SSD's start values, stop time and step (from the
    DefaultExperiment and the scenario annotation unless given); returns its structured array, rows
    labelled with the time before each step (see the module docstring). With a `run_log`, the FMUs'
    messages and the steps go there. A failed call raises fmpy's exception, after the FMUs are freed
    and the extracted files removed.

    fmpy's own code runs, with hooks local to this call (`_call_local`): its instantiate_fmu, do_step
    and free_fmu wrapped, its FMU2Slave logging into `run_log`, and the extraction of the package
    recorded. ConfigurationError for a package with FMI 3.0 components (`fmpy_cannot_simulate`).
    """
    problem = fmpy_cannot_simulate(Path(ssp))
    if problem is not None:
        raise ConfigurationError(f"{ssp}: {problem}")
    stored = _stored_settings(Path(ssp))
    stop = stop_time if stop_time is not None else stored.stop_time
    step = step if step is not None else float(stored.scenario["stepSize"]) if "stepSize" in stored.scenario else None
    if stop is None or step is None or not (math.isfinite(stop) and math.isfinite(step) and step > 0):
        raise ConfigurationError(f"{ssp}: give the stop time and the step, the package does not hold them")
    components: List[Any] = []         # instantiated (or being instantiated) and not yet freed
    extracted: List[Optional[str]] = []
    logging = {} if run_log is None else {"FMU2Slave": _slave_logging_to(run_log)}
    instantiate = _call_local(fmpy_ssp.instantiate_fmu, **logging)

    def observed_extract(*args, **kwargs):
        extracted.append(fmpy_ssp.extract(*args, **kwargs))
        return extracted[-1]

    def observed_instantiate(component, *args, **kwargs):
        components.append(component)
        instantiate(component, *args, **kwargs)

    def observed_free(component):
        fmpy_ssp.free_fmu(component)
        components.remove(component)      # freed: not again after a later failure

    def observed_step(component, time, step_size):
        if run_log is not None:
            run_log.step_began(component, time)
        fmpy_ssp.do_step(component, time, step_size)
        if run_log is not None:
            run_log.step_ended(component, time + step_size)

    simulate = _call_local(fmpy_ssp.simulate_ssp, extract=observed_extract, instantiate_fmu=observed_instantiate,
                           do_step=observed_step, free_fmu=observed_free)
    try:
        return simulate(str(ssp), start_time=stored.start_time, stop_time=stop, step_size=step,
                        parameter_set=fmpy_parameter_set(Path(ssp)))
    except Exception:
        for component in components:      # fmi2FreeInstance only: fmi2Terminate is not allowed after an error
            fmu = getattr(component, "fmu", None)
            if fmu is not None:
                if getattr(fmu, "component", None) is not None:
                    fmu.freeInstance()
                else:                     # fmi2Instantiate failed: only the library is loaded
                    fmu.freeLibrary()
            extracted.append(getattr(component, "unzipdir", None))
        for directory in filter(None, extracted):
            shutil.rmtree(directory, ignore_errors=True)
        raise
