"""A co-simulation system and the checks made before its first step.

A `SystemSpec` names FMU instances, output-to-input connections, start values and the
variables to record. `plan_system` reads every model description and turns the spec into a
`SystemPlan` (what each instance sets, gets and records, and the order the master visits the
instances in), or raises `ConfigurationError` with one line a user understands:

* an FMU file is missing, is not a zip with a modelDescription.xml, is not FMI 2.0 co-simulation;
* a connection names an unknown instance or variable, does not go from an output to an input,
  joins different types (only Real signals are exchanged) or different units (units are equal
  when their names or their unit definitions, base-unit exponents, factor and offset, agree);
  an input is connected twice;
* a start value names an unknown variable or one that cannot be set (an output, a calculated
  parameter, a constant, a connected input), or does not parse or lies outside [min, max];
* an input is left unconnected without a start value given in the spec. The start value in the
  modelDescription does not count: FMI 2.0 gives every input one, so counting it would accept a
  forgotten connection (e.g. a plant torque silently held at 0); an input meant to stay constant
  is given its value explicitly (``--set plant.tau[2]=0``);
* an algebraic loop: a cycle of connections through outputs that depend directly on inputs,
  according to the ``dependencies`` of ModelStructure/Outputs (an output without the attribute
  depends on every input, FMI 2.0 section 2.2.8; an empty attribute breaks a loop).

Order of the instances. Instance B must come after instance A when B has an input connected to
an output of A and some output of B depends directly on that input: B's outputs are only
consistent once A's are known. The order is the topological order of these edges, ties broken
by declaration order. Each communication point is then resolved in one pass (set the inputs of
an instance, get its outputs, next instance), and the Gauss-Seidel sweep uses the same order.
A cycle of these edges between instances without an algebraic loop between variables (possible
when an instance has several outputs with different dependencies) would need several passes
per communication point and is rejected as well.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Sequence, Set, Tuple

from fmpy.model_description import ModelDescription, ModelVariable

from ..errors import ConfigurationError
from .fmu_description import (
    output_dependencies,
    read_description,
    units_match,
    variable_unit,
)
from .recorder import column_name

SETTABLE_VARIABILITIES = ("fixed", "tunable", "discrete", "continuous")


@dataclass(frozen=True, order=True)
class VariableRef:
    """``instance.variable``; the variable part is an FMI name (``delta[1,2]``)."""

    instance: str
    name: str

    @classmethod
    def parse(cls, text: str) -> "VariableRef":
        """Parse ``instance.variable``; the CSV spelling ``delta[1;2]`` is accepted for ``delta[1,2]``."""
        instance, dot, name = text.strip().partition(".")
        if not dot or not instance or not name:
            raise ConfigurationError(f"'{text}' does not name a variable as instance.variable")
        return cls(instance, name.replace(";", ","))

    def __str__(self) -> str:
        return f"{self.instance}.{self.name}"


@dataclass(frozen=True)
class Connection:
    source: VariableRef
    target: VariableRef

    def __str__(self) -> str:
        return f"{self.source} -> {self.target}"


@dataclass
class SystemSpec:
    """What to simulate.

    instances: instance name -> FMU file, in the order of the CSV columns.
    values: start values (parameters, unconnected inputs), as text or numbers.
    record: variables recorded besides the connected outputs, which are always recorded; a base
        name (``plant.delta``) stands for all its elements.
    record_outputs_of: instances whose every output is recorded.
    inquire: variables read once after initialization (e.g. a parameter a metric needs);
        names an instance does not have are skipped.
    """

    instances: Dict[str, Path]
    connections: List[Connection] = field(default_factory=list)
    values: Dict[VariableRef, Any] = field(default_factory=dict)
    record: List[VariableRef] = field(default_factory=list)
    record_outputs_of: List[str] = field(default_factory=list)
    inquire: List[VariableRef] = field(default_factory=list)
    start_time: float = 0.0


@dataclass
class UnitPlan:
    """One instance: the values it is given, what it gets each step and where its inputs come from.

    outputs: variables fetched by one fmi2GetReal per step, in model order; they occupy
        positions offset .. offset+len(outputs)-1 of the system's output row.
    inputs: connected inputs with the position of their source in the output row.
    """

    name: str
    path: Path
    description: ModelDescription
    values: List[Tuple[ModelVariable, Any]] = field(default_factory=list)
    outputs: List[ModelVariable] = field(default_factory=list)
    inputs: List[Tuple[ModelVariable, int]] = field(default_factory=list)
    offset: int = 0


@dataclass
class SystemPlan:
    units: List[UnitPlan]
    order: List[int]                                   # positions in `units`, see module docstring
    columns: List[str]                                 # output row columns, without time
    inquire: List[Tuple[str, int, ModelVariable]]      # (name, unit position, variable)
    start_time: float = 0.0


# -- values -----------------------------------------------------------------------------------------

def parse_value(ref: VariableRef, variable: ModelVariable, value: Any) -> Any:
    """Convert a start value to the variable's FMI type and check it against min and max."""
    text = str(value).strip()
    kind = variable.type
    try:
        if kind == "Real":
            parsed: Any = float(text)
            if not math.isfinite(parsed):
                raise ValueError
        elif kind in ("Integer", "Enumeration"):
            parsed = int(text)
        elif kind == "Boolean":
            lowered = text.lower()
            if lowered not in ("true", "false", "1", "0"):
                raise ValueError
            parsed = lowered in ("true", "1")
        else:
            parsed = text
    except ValueError:
        raise ConfigurationError(f"bad value for {ref}: '{value}' is not a finite {kind}") from None
    if kind in ("Real", "Integer"):
        low = float(variable.min) if variable.min is not None else -math.inf
        high = float(variable.max) if variable.max is not None else math.inf
        if parsed < low:
            raise ConfigurationError(f"bad value for {ref}: {parsed} is below its minimum {variable.min}")
        if parsed > high:
            raise ConfigurationError(f"bad value for {ref}: {parsed} is above its maximum {variable.max}")
    return parsed


# -- planning -------------------------------------------------------------------------------------

class _Lookup:
    """Model descriptions by instance, with name lookups that fail in one helpful line."""

    def __init__(self, spec: SystemSpec):
        if not spec.instances:
            raise ConfigurationError("the system has no FMU instances")
        self.descriptions = {name: read_description(name, path) for name, path in spec.instances.items()}
        self.variables = {name: {v.name: v for v in md.modelVariables}
                          for name, md in self.descriptions.items()}

    def variable(self, ref: VariableRef, context: str) -> ModelVariable:
        if ref.instance not in self.variables:
            hint = _hint(ref.instance, self.variables)
            raise ConfigurationError(f"{context}: unknown instance '{ref.instance}' in {ref}{hint}")
        variables = self.variables[ref.instance]
        if ref.name not in variables:
            model = self.descriptions[ref.instance].modelName
            raise ConfigurationError(f"{context}: {ref.instance} ({model}) has no variable "
                                     f"'{ref.name}'{_hint(ref.name, variables)}")
        return variables[ref.name]

    def elements(self, ref: VariableRef, context: str) -> List[ModelVariable]:
        """The variable, or all elements ``name[...]`` when `ref` is an array's base name."""
        variables = self.variables.get(ref.instance, {})
        if ref.name not in variables:
            elements = [v for n, v in variables.items() if n.startswith(ref.name + "[")]
            if elements:
                return elements
        return [self.variable(ref, context)]


def _hint(name: str, choices) -> str:
    close = difflib.get_close_matches(name, list(choices), n=3)
    return f" (did you mean {', '.join(close)}?)" if close else ""


def plan_system(spec: SystemSpec) -> SystemPlan:
    """Check `spec` and work out what every instance sets, gets and records; see the module docstring."""
    look = _Lookup(spec)
    names = list(spec.instances)
    position = {name: i for i, name in enumerate(names)}
    units = [UnitPlan(name, Path(spec.instances[name]), look.descriptions[name]) for name in names]

    sources: Dict[VariableRef, VariableRef] = {}
    for c in spec.connections:
        _check_connection(look, c, sources)
        sources[c.target] = c.source

    for ref, value in spec.values.items():
        variable = look.variable(ref, f"value for {ref}")
        _check_settable(ref, variable, sources)
        units[position[ref.instance]].values.append((variable, parse_value(ref, variable, value)))

    for unit in units:
        for v in unit.description.modelVariables:
            ref = VariableRef(unit.name, v.name)
            if v.causality == "input" and ref not in sources and ref not in spec.values:
                raise ConfigurationError(
                    f"input {ref} is not connected and has no start value; connect it or give it a "
                    f"value (--set {ref}=VALUE)")

    fetched = _fetched_variables(look, spec, sources)
    for unit in units:
        unit.outputs = [v for v in unit.description.modelVariables if (unit.name, v.name) in fetched]

    columns: List[str] = []
    row_position: Dict[VariableRef, int] = {}
    for unit in units:
        unit.offset = len(columns)
        for v in unit.outputs:
            row_position[VariableRef(unit.name, v.name)] = len(columns)
            columns.append(column_name(unit.name, v.name))
    for target, source in sources.items():
        variable = look.variables[target.instance][target.name]
        units[position[target.instance]].inputs.append((variable, row_position[source]))
    for unit in units:
        unit.inputs.sort(key=lambda item: item[0].valueReference)

    dependencies = {name: output_dependencies(md) for name, md in look.descriptions.items()}
    _reject_algebraic_loops(spec.connections, dependencies)
    order = _instance_order(names, spec.connections, dependencies)

    inquire = [(str(ref), position[ref.instance], look.variables[ref.instance][ref.name])
               for ref in spec.inquire
               if ref.name in look.variables.get(ref.instance, {})]
    return SystemPlan(units, [position[n] for n in order], columns, inquire, spec.start_time)


def _check_connection(look: _Lookup, c: Connection, sources: Dict[VariableRef, VariableRef]) -> None:
    context = f"connection {c}"
    src, dst = look.variable(c.source, context), look.variable(c.target, context)
    if src.causality != "output":
        raise ConfigurationError(f"{context}: {c.source} is not an output (causality {src.causality})")
    if dst.causality != "input":
        raise ConfigurationError(f"{context}: {c.target} is not an input (causality {dst.causality})")
    if src.type != dst.type:
        raise ConfigurationError(f"{context}: type mismatch, {c.source} is {src.type}, {c.target} is {dst.type}")
    if src.type != "Real":
        raise ConfigurationError(f"{context}: only Real signals can be connected, not {src.type}")
    md_src, md_dst = look.descriptions[c.source.instance], look.descriptions[c.target.instance]
    unit_src, unit_dst = variable_unit(src), variable_unit(dst)
    if not units_match(md_src, unit_src, md_dst, unit_dst):
        raise ConfigurationError(f"{context}: unit mismatch, {c.source} is in {unit_src}, "
                                 f"{c.target} is in {unit_dst}")
    if c.target in sources:
        raise ConfigurationError(f"{context}: {c.target} is already connected to {sources[c.target]}")


def _check_settable(ref: VariableRef, variable: ModelVariable, sources: Dict[VariableRef, VariableRef]) -> None:
    if variable.causality == "input":
        if ref in sources:
            raise ConfigurationError(f"start value for {ref}: the input is connected to {sources[ref]}")
        return
    if variable.causality != "parameter" or variable.variability not in SETTABLE_VARIABILITIES:
        raise ConfigurationError(f"{ref} cannot be given a value: it is a {variable.variability} "
                                 f"{variable.causality}, not a parameter or an input")


def _fetched_variables(look: _Lookup, spec: SystemSpec,
                       sources: Dict[VariableRef, VariableRef]) -> Set[Tuple[str, str]]:
    """Variables got every step: connected outputs and recorded variables (Real, not inputs)."""
    fetched = {(s.instance, s.name) for s in sources.values()}
    for instance in spec.record_outputs_of:
        if instance not in look.descriptions:
            raise ConfigurationError(f"record: unknown instance '{instance}'{_hint(instance, look.descriptions)}")
        fetched |= {(instance, v.name) for v in look.descriptions[instance].modelVariables
                    if v.causality == "output" and v.type == "Real"}
    for ref in spec.record:
        for v in look.elements(ref, "record"):
            if v.type != "Real":
                raise ConfigurationError(f"record: {ref.instance}.{v.name} is {v.type}; only Real variables "
                                         f"are recorded")
            if v.causality == "input":
                raise ConfigurationError(f"record: {ref.instance}.{v.name} is an input; record the output "
                                         f"connected to it instead")
            fetched.add((ref.instance, v.name))
    return fetched


def _reject_algebraic_loops(connections: Sequence[Connection], dependencies: Dict[str, Dict[str, Set[str]]]) -> None:
    """Depth-first search for a cycle output -> input -> (direct feedthrough) output."""
    feeds: Dict[Tuple[str, str], List[Tuple[str, str]]] = {}   # output -> outputs reached in one hop
    for c in connections:
        reached = [(c.target.instance, out) for out, inputs in dependencies[c.target.instance].items()
                   if c.target.name in inputs]
        feeds.setdefault((c.source.instance, c.source.name), []).extend(reached)
    state: Dict[Tuple[str, str], int] = {}            # 1 on the current path, 2 done
    path: List[Tuple[str, str]] = []

    def visit(node: Tuple[str, str]) -> None:
        state[node] = 1
        path.append(node)
        for nxt in feeds.get(node, ()):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt]
                raise ConfigurationError("algebraic loop (a cycle through direct feedthrough): "
                                         + " -> ".join(f"{i}.{n}" for i, n in cycle))
            if nxt not in state:
                visit(nxt)
        path.pop()
        state[node] = 2

    for node in list(feeds):
        if node not in state:
            visit(node)


def _instance_order(names: Sequence[str], connections: Sequence[Connection],
                    dependencies: Dict[str, Dict[str, Set[str]]]) -> List[str]:
    """Topological order of the direct-feedthrough edges between instances (module docstring)."""
    feedthrough_inputs = {name: set().union(*deps.values()) if deps else set()
                          for name, deps in dependencies.items()}
    before: Dict[str, Set[str]] = {name: set() for name in names}
    for c in connections:
        if c.target.name in feedthrough_inputs[c.target.instance]:
            before[c.target.instance].add(c.source.instance)
    order: List[str] = []
    while len(order) < len(names):
        ready = [n for n in names if n not in order and before[n] <= set(order)]
        if not ready:
            stuck = [n for n in names if n not in order]
            raise ConfigurationError(f"instances {', '.join(stuck)} feed each other's direct-feedthrough "
                                     f"inputs in a cycle; this master resolves a communication point in "
                                     f"one pass and cannot order them")
        order.append(ready[0])
    return order
