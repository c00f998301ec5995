"""The paper's closed loop as an SSP 1.0 package, and SSP packages as systems of the orchestrator.

`write_ssp` packs a scenario of `engines.scenarios` (its instances, connections and start
values) into ``FILE.ssp``: a zip archive with ``SystemStructure.ssd`` and the three FMUs under
``resources/``. The SSD holds

* one Component per instance, with a Connector for every input it is fed and every output the
  orchestrator records for the scenario (type and unit of the FMU variable);
* the scenario's Connections;
* the scenario's start values as an inline ParameterSet in each Component's ParameterBindings;
* the units of the connectors, the DefaultExperiment (start and stop time) and an annotation
  ``org.flexarm-cosim.scenario`` with the case, controller, alpha, master algorithm, step and
  output interval, which SSP 1.0 has no element for.

`read_ssp_system` reads such a package (or any SSP 1.0 package of FMI 2.0 co-simulation components
in one flat system) back into the orchestrator's `system.SystemSpec`, so that the orchestrator can
run it (``flexarm run --ssp FILE.ssp``).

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
  failed run (the package's own extraction directory stays; fmpy keeps it in a local variable).
"""
from __future__ import annotations

import math
import shutil
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple
from xml.etree.ElementTree import Element, SubElement, fromstring, register_namespace, tostring

from fmpy import fmi2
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
}
for _prefix, _uri in NS.items():
    register_namespace(_prefix, _uri)

SSD_NAME = "SystemStructure.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
SCENARIO_ANNOTATION = "org.flexarm-cosim.scenario"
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
        version="1.0", name=scenario.name, description=f"{scenario.name}: the closed loop of Fig. 1 of Tang, "
        "Sun, Sun, Hu (IJCAS 2006), NN tip control of a two-link flexible arm",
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
    root.append(_units_xml(plan))
    SubElement(root, _q("ssd", "DefaultExperiment"), dict(startTime="0.0", stopTime=repr(scenario.stop_time)))
    annotation = SubElement(SubElement(root, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                            dict(type=SCENARIO_ANNOTATION))
    settings = dict(case=str(scenario.case), controller=scenario.controller, alpha=repr(scenario.alpha),
                    master=scenario.master, stepSize=repr(scenario.step))
    if scenario.effective_output_interval() is not None:
        settings["outputInterval"] = repr(scenario.effective_output_interval())
    SubElement(annotation, _q("fx", "Scenario"), settings)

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
        parameter_set = SubElement(values, _q("ssv", "ParameterSet"), dict(version="1.0", name=f"{scenario.name}.{unit.name}"))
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
    """ssd:Units: every unit of a connector, with its SI base-unit exponents."""
    names = sorted({v.unit for u in plan.units for v in [*(i for i, _ in u.inputs), *u.outputs] if v.unit})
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


def _stored_settings(ssp: Path) -> Tuple[Optional[float], Dict[str, str]]:
    """The DefaultExperiment's stop time (or None) and the attributes of the scenario annotation."""
    with zipfile.ZipFile(ssp) as archive:
        root = fromstring(archive.read(SSD_NAME))
    experiment = root.find(_q("ssd", "DefaultExperiment"))
    stop = None if experiment is None or experiment.get("stopTime") is None else float(experiment.get("stopTime"))
    for annotation in root.iterfind(f"{_q('ssd', 'Annotations')}/{_q('ssc', 'Annotation')}"):
        node = annotation.find(_q("fx", "Scenario"))
        if annotation.get("type") == SCENARIO_ANNOTATION and node is not None:
            return stop, dict(node.attrib)
    return stop, {}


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
        connections=[Connection(VariableRef(c.startElement, c.startConnector), VariableRef(c.endElement, c.endConnector))
                     for c in ssd.system.connections],
        values={VariableRef(c.name, p.name): p.value for c in components for p in _parameters(c)},
        record=[VariableRef(c.name, k.name) for c in components for k in c.connectors if k.kind == "output"])
    stop, settings = _stored_settings(ssp)
    return SspSystem(spec=spec, stop_time=stop,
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


@contextmanager
def _observed_fmpy_run(run_log: Optional[FmpyRunLog]) -> Iterator[List[object]]:
    """Wrap fmpy.ssp.simulation's instantiate_fmu and do_step for one run (see the module docstring):
    yields the list of the components instantiated; with a `run_log`, the FMUs log into it instead of
    through fmpy's default callbacks, and every step is recorded there."""
    instantiated: List[object] = []
    instantiate, step, callbacks = fmpy_ssp.instantiate_fmu, fmpy_ssp.do_step, fmi2.defaultCallbacks
    routed = InstanceCallbacks(run_log.record) if run_log is not None else None

    def observed_instantiate(component, *args, **kwargs):
        instantiate(component, *args, **kwargs)
        instantiated.append(component)

    def observed_step(component, time, step_size):
        if run_log is not None:
            run_log.step_began(component, time)
        step(component, time, step_size)
        if run_log is not None:
            run_log.step_ended(component, time + step_size)

    fmpy_ssp.instantiate_fmu, fmpy_ssp.do_step = observed_instantiate, observed_step
    if routed is not None:
        fmi2.defaultCallbacks = routed.functions      # FMU2Slave.instantiate reads it at every call
    try:
        yield instantiated
    finally:
        fmpy_ssp.instantiate_fmu, fmpy_ssp.do_step, fmi2.defaultCallbacks = instantiate, step, callbacks


def simulate_with_fmpy(ssp: Path, stop_time: Optional[float] = None, step: Optional[float] = None,
                       run_log: Optional[FmpyRunLog] = None):
    """``fmpy.ssp.simulation.simulate_ssp`` with the SSD's start values, stop time and step (from the
    DefaultExperiment and the scenario annotation unless given); returns its structured array, rows
    labelled with the time before each step (see the module docstring). With a `run_log`, the FMUs'
    messages and the steps go there. A failed call raises fmpy's exception, after the FMUs are freed."""
    stored_stop, settings = _stored_settings(Path(ssp))
    stop = stop_time if stop_time is not None else stored_stop
    step = step if step is not None else float(settings["stepSize"]) if "stepSize" in settings else None
    if stop is None or step is None or not (math.isfinite(stop) and math.isfinite(step) and step > 0):
        raise ConfigurationError(f"{ssp}: give the stop time and the step, the package does not hold them")
    with _observed_fmpy_run(run_log) as instantiated:
        try:
            return fmpy_ssp.simulate_ssp(str(ssp), start_time=0.0, stop_time=stop, step_size=step,
                                         parameter_set=fmpy_parameter_set(Path(ssp)))
        except Exception:
            for component in instantiated:      # fmi2FreeInstance only: fmi2Terminate is not allowed after an error
                component.fmu.freeInstance()
                shutil.rmtree(component.unzipdir, ignore_errors=True)
            raise
