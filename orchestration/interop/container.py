"""The paper's closed loop as one FMU (``ClosedLoop.fmu``): this project's master over the loop's three
FMUs, nested in it.

`write_container_fmu` packs a scenario of `engines.scenarios` (trajectory, controller and plant
FMUs, their connections and start values, the master and its step) into one FMI 2.0 co-simulation
FMU, built like the project's other FMUs (pythonfmu's binary behind the loader of
``fmus/loader``, `packaging.build.assemble_fmu`), whose slave is `closed_loop_slave.ClosedLoop`:
it runs the scenario's master (implicit by default) at the scenario's step in the FMU's own
process, takes any communication step a host asks for (canHandleVariableCommunicationStepSize),
returns fmi2Discard with the reason when the arm diverges, and saves, restores and serializes its
state with the nested FMUs' states. ``fmpy simulate ClosedLoop.fmu`` runs the scenario; at points
on the scenario's step grid, with the results of ``flexarm run`` at the same master and step.

The FMU exposes

* outputs: the plant's y, y_dot, d, theta, y_tip, tip_x, tip_y, the controller's tau, e, W_norm,
  V_norm and the trajectory's y_d, y_d_dot, y_d_ddot (same names, units and descriptions);
* parameters (fixed, start = the scenario's value): the plant's m_p, J_p, damping and alpha, every
  parameter of the controller (its gains first), and any other variable the scenario sets
  (named ``instance_variable`` if its name is taken).

It carries a renamed copy (`package_name` of ``ClosedLoop``) of the ``flexarm`` modules the slave
runs (`carried_files`: ``fmus.base``, ``fmus.c_compiler``, ``orchestration.errors``,
``orchestration.cosim`` with the C of its Gauss-Seidel steps, the slave), which import each other relatively; fmpy and numpy come from the Python environment, as
for the other FMUs. Its resources hold the nested FMU files (``nested/``) and the configuration
(``closed_loop.json``) the slave reads.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any, Dict, List, Tuple

from fmpy.model_description import ModelVariable

import flexarm.fmus
import flexarm.orchestration
from flexarm.orchestration.cosim.stepwise import STEPWISE_MASTERS
from flexarm.orchestration.cosim.system import SystemPlan, SystemSpec, plan_system
from flexarm.orchestration.engines.scenarios import CONTROLLER, PLANT, TRAJECTORY, Scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.interop import closed_loop_slave
from flexarm.orchestration.packaging.build import assemble_fmu, compile_loader, package_name

MODEL_NAME = "ClosedLoop"
EXPOSED_OUTPUTS = (
    (PLANT, ("y", "y_dot", "d", "theta", "y_tip", "tip_x", "tip_y")),
    (CONTROLLER, ("tau", "e", "W_norm", "V_norm")),
    (TRAJECTORY, ("y_d", "y_d_dot", "y_d_ddot")),
)
EXPOSED_PLANT_PARAMETERS = ("m_p", "J_p", "damping", "alpha")
FMUS_DIR = Path(flexarm.fmus.__file__).resolve().parent
ORCHESTRATION_DIR = Path(flexarm.orchestration.__file__).resolve().parent
SLAVE_MODULE = "orchestration.interop.closed_loop_slave"


def carried_files() -> Dict[str, Path]:
    """{path inside the FMU's package copy: source file}: the copy mirrors the ``flexarm`` namespace
    (``fmus/``, ``orchestration/``) with what the slave imports; its root's ``__init__.py`` is the
    (empty) one of ``fmus``."""
    files = {"__init__.py": FMUS_DIR / "__init__.py", "fmus/__init__.py": FMUS_DIR / "__init__.py",
             "orchestration/__init__.py": ORCHESTRATION_DIR / "__init__.py",
             "fmus/c_compiler.py": FMUS_DIR / "c_compiler.py",
             "orchestration/errors.py": ORCHESTRATION_DIR / "errors.py",
             f"{SLAVE_MODULE.replace('.', '/')}.py": Path(closed_loop_slave.__file__).resolve()}
    for folder, prefix in ((FMUS_DIR / "base", "fmus/base"), (ORCHESTRATION_DIR / "cosim", "orchestration/cosim")):
        files.update({f"{prefix}/{path.name}": path for path in sorted(folder.glob("*.py"))})
    # the C of the masters' steps, compiled on first use (cosim.native_steps, cosim.implicit_native)
    files.update({f"orchestration/cosim/native/{path.name}": path
                  for path in sorted((ORCHESTRATION_DIR / "cosim" / "native").glob("*.[ch]"))})
    return files


def _base(name: str) -> str:
    return name.split("[", 1)[0]


def _exposed(plan: SystemPlan) -> Tuple[List[Tuple[str, ModelVariable]], List[Tuple[str, ModelVariable, Any]]]:
    """(outputs, parameters) of the FMU: [(instance, nested variable)] and [(instance, nested
    variable, start)], each in the order of the module docstring (a start value as the system plan
    holds it: text or a number)."""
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


def _typed(variable: ModelVariable, value: Any) -> Any:
    """A start value (text or number) as the JSON number or boolean of the variable's type."""
    if variable.type == "Real":
        return float(value)
    if variable.type == "Boolean":
        return str(value).strip().lower() in ("true", "1")
    return int(value)


def _declarations(plan: SystemPlan) -> List[Dict[str, Any]]:
    """The FMU's variables (`closed_loop_slave.ClosedLoop` declares them): one per exposed base name
    of a nested instance, an array over its elements ``[1]`` .. ``[n]``, outputs first."""
    outputs, parameters = _exposed(plan)
    groups: Dict[Tuple[str, str], List[Tuple[ModelVariable, Any]]] = {}
    causality: Dict[Tuple[str, str], str] = {}
    exposed = [(i, v, None, "output") for i, v in outputs] + [(i, v, s, "parameter") for i, v, s in parameters]
    for instance, variable, start, kind in exposed:
        key = (instance, _base(variable.name))
        groups.setdefault(key, []).append((variable, start))
        causality[key] = kind
    declarations, names = [], set()
    for (instance, base), elements in groups.items():
        shape = [] if elements[0][0].name == base else [len(elements)]
        if shape and [v.name for v, _ in elements] != [f"{base}[{i}]" for i in range(1, len(elements) + 1)]:
            raise ConfigurationError(f"{instance}.{base}: only scalars and vectors can be exposed by the closed-loop FMU")
        name = base if base not in names else f"{instance}_{base}"
        names.add(name)
        first = elements[0][0]
        declaration: Dict[str, Any] = dict(
            name=name, causality=causality[(instance, base)], shape=shape, type=first.type,
            description=f"{instance}: {first.description}" if first.description else instance,
            sources=[f"{instance}.{v.name}" for v, _ in elements])
        if first.type == "Real":
            declaration["unit"] = first.unit or "1"
        if declaration["causality"] == "parameter":
            starts = [_typed(v, value) for v, value in elements]
            declaration["start"] = starts if shape else starts[0]
            for bound in ("min", "max"):
                if getattr(first, bound) is not None:
                    declaration[bound] = _typed(first, getattr(first, bound))
        declarations.append(declaration)
    return declarations


def configuration(scenario: Scenario, spec: SystemSpec, plan: SystemPlan) -> Dict[str, Any]:
    """resources/closed_loop.json (`closed_loop_slave`)."""
    if scenario.master not in STEPWISE_MASTERS or scenario.step_tolerance is not None:
        raise ConfigurationError(f"the closed-loop FMU runs a master at a fixed step ({', '.join(STEPWISE_MASTERS)}); "
                                 f"not master {scenario.master!r} with step control")
    interval = scenario.effective_output_interval() or scenario.step
    return {
        "description": f"{scenario.name}: the closed loop of Fig. 1 of Tang, Sun, Sun, Hu (IJCAS 2006), NN tip "
                       f"control of a two-link flexible arm, as one FMU (master {scenario.master}, internal step "
                       f"{scenario.step:g} s)",
        "default_experiment": dict(start_time=0.0, stop_time=scenario.stop_time, step_size=interval),
        "master": scenario.master, "step": scenario.step,
        "instances": {name: Path(path).name for name, path in spec.instances.items()},
        "connections": [[str(c.source), str(c.target)] for c in spec.connections],
        "record": [str(r) for r in spec.record], "record_outputs_of": list(spec.record_outputs_of),
        "variables": _declarations(plan),
    }


def write_container_fmu(scenario: Scenario, fmus: Dict[str, Path], out: Path) -> Path:
    """Write `scenario` (`make_scenario`) with the FMU files `fmus` (model name -> path, `find_fmus`)
    as the closed-loop FMU `out`; returns `out`. ConfigurationError if the scenario cannot be packed
    (a step-controlled master, FMUs that cannot serialize their state, a bad start value)."""
    spec = scenario.system(fmus)
    plan = plan_system(spec)
    settings = configuration(scenario, spec, plan)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="flexarm_closed_loop_") as work:
        work_dir = Path(work)
        (work_dir / closed_loop_slave.CONFIGURATION).write_text(json.dumps(settings, indent=1) + "\n")
        nested = work_dir / closed_loop_slave.NESTED
        nested.mkdir()
        for path in spec.instances.values():
            (nested / Path(path).name).write_bytes(Path(path).read_bytes())
        package = f"{package_name(MODEL_NAME)}.{SLAVE_MODULE}"
        return assemble_fmu(MODEL_NAME, package, carried_files(), out, compile_loader(work_dir),
                            resources=[work_dir / closed_loop_slave.CONFIGURATION, nested])
