"""The FMI 2.0 rules fmpy's validation leaves out, and the project's policy, on a modelDescription
(`model_description_problems`; the ``fmi`` check). The rules FMI 3.0 shares with FMI 2.0 are written
once here, for both: `header_problems`, `variable_problems`, `structure_problems` (`fmi3_rules` has
the FMI 3.0 entry)."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Set

GENERATION_ATTRIBUTES = ("description", "author", "license", "version", "generationTool", "generationDateAndTime")

#: Legal causality/variability pairs and their legal ``initial`` values, the first being the default
#: (FMI 2.0 section 2.2.7; an empty tuple: ``initial`` is not allowed).
_INITIAL = {
    **{("parameter", v): ("exact",) for v in ("fixed", "tunable")},
    **{(c, v): ("calculated", "approx") for c in ("calculatedParameter", "local") for v in ("fixed", "tunable")},
    **{("input", v): () for v in ("discrete", "continuous")},
    **{(c, v): ("calculated", "exact", "approx") for c in ("output", "local") for v in ("discrete", "continuous")},
    **{(c, "constant"): ("exact",) for c in ("output", "local")},
    ("independent", "continuous"): (),
}


def model_description_problems(xml: bytes) -> List[str]:
    """FMI 2.0 rules fmpy's validation does not check, and the project's policy, on a modelDescription:

    * every legal causality/variability/initial combination (FMI 2.0 section 2.2.7), a start value
      exactly where one is required (initial exact or approx, and every input), continuous only for Real;
    * every Real variable has a unit defined in UnitDefinitions, and its displayUnit, if any, is one of
      that unit's; every variable has a description;
    * ModelStructure: Outputs lists every output once, in order, with dependencies that are inputs,
      ascending, without repetition and matching dependenciesKind; InitialUnknowns lists exactly the
      outputs with initial approx or calculated and the calculated parameters, ascending, with
      dependencies on knowns (inputs, parameters, variables with a start value);
    * description, author, license, version, generationTool and generationDateAndTime are filled;
      a DefaultExperiment with stepSize and stopTime;
    * canHandleVariableCommunicationStepSize is true.
    """
    root = ET.fromstring(xml)
    problems = header_problems(root)
    if root.find("CoSimulation") is None:
        return problems
    units = defined_units(root)
    variables = root.findall("ModelVariables/ScalarVariable")
    for variable in variables:
        typed = next(iter(variable), None)
        problems += variable_problems(variable, typed, typed.tag if typed is not None else None, units, ("Real",))
    problems += structure_problems(root.find("ModelStructure"), {i + 1: v for i, v in enumerate(variables)},
                                   _FMI2_STRUCTURE)
    return problems


def header_problems(root: ET.Element) -> List[str]:
    """The generation attributes, the DefaultExperiment and the CoSimulation element (FMI 2.0 and 3.0)."""
    problems = [f"fmiModelDescription has no {attribute}" for attribute in GENERATION_ATTRIBUTES
                if not (root.get(attribute) or "").strip()]
    experiment = root.find("DefaultExperiment")
    if experiment is None or experiment.get("stepSize") is None or experiment.get("stopTime") is None:
        problems.append("no DefaultExperiment with stepSize and stopTime")
    cosim = root.find("CoSimulation")
    if cosim is None:
        return problems + ["no CoSimulation element"]
    if cosim.get("canHandleVariableCommunicationStepSize") != "true":
        problems.append("canHandleVariableCommunicationStepSize must be true")
    return problems


def defined_units(root: ET.Element) -> Dict[Optional[str], Set[Optional[str]]]:
    """The units of UnitDefinitions and the names of their display units."""
    return {u.get("name"): {d.get("name") for d in u.findall("DisplayUnit")} for u in root.findall("UnitDefinitions/Unit")}


def variable_problems(variable: ET.Element, typed: Optional[ET.Element], kind: Optional[str],
                      units: Mapping[Optional[str], Set[Optional[str]]], real_kinds: Sequence[str],
                      other_kinds_variability: str = "continuous") -> List[str]:
    """The rules on one variable: `variable` holds name, causality, variability, initial and
    description, `typed` the start value, unit and display unit (FMI 2.0: the type element inside,
    FMI 3.0: the variable itself), `kind` is its type's name and `real_kinds` those that have units
    and can be continuous; a variable of another kind without variability has `other_kinds_variability`
    (FMI 2.0: continuous, as every variable; FMI 3.0: discrete)."""
    name = variable.get("name")
    causality = variable.get("causality", "local")
    variability = variable.get("variability", "continuous" if kind in real_kinds else other_kinds_variability)
    problems = []
    if not (variable.get("description") or "").strip():
        problems.append(f"{name}: no description")
    if (causality, variability) not in _INITIAL:
        return problems + [f"{name}: causality {causality} with variability {variability} is not allowed"]
    if variability == "continuous" and kind not in real_kinds:
        problems.append(f"{name}: only {' or '.join(real_kinds)} variables can be continuous, not {kind}")
    allowed = _INITIAL[(causality, variability)]
    initial = variable.get("initial")
    if initial is not None and initial not in allowed:
        problems.append(f"{name}: initial {initial} is not allowed for a {variability} {causality}"
                        + (f" (allowed: {', '.join(allowed)})" if allowed else " (no initial allowed)"))
    effective = initial or (allowed[0] if allowed else None)
    has_start = typed is not None and typed.get("start") is not None
    needs_start = effective in ("exact", "approx") or causality == "input"
    if needs_start and not has_start:
        problems.append(f"{name}: {causality} with initial {effective} needs a start value")
    if not needs_start and has_start:
        problems.append(f"{name}: a start value is not allowed with initial {effective}")
    if typed is not None and kind in real_kinds:
        unit = typed.get("unit")
        if not unit:
            problems.append(f"{name}: a {kind} variable without unit")
        elif unit not in units:
            problems.append(f"{name}: unit {unit} is not defined in UnitDefinitions")
        elif typed.get("displayUnit") and typed.get("displayUnit") not in units[unit]:
            problems.append(f"{name}: display unit {typed.get('displayUnit')} is not defined for unit {unit}")
    return problems


@dataclass(frozen=True)
class StructureForm:
    """How a version writes ModelStructure: the element paths of the outputs and initial unknowns,
    the attribute naming a variable (``index`` in FMI 2.0, ``valueReference`` in FMI 3.0), and
    whether a variable's start value sits in its type element (FMI 2.0) or on itself (FMI 3.0)."""

    outputs: str
    initial_unknowns: str
    key: str
    start_in_type: bool


_FMI2_STRUCTURE = StructureForm("Outputs/Unknown", "InitialUnknowns/Unknown", "index", True)


def _numbers(text: Optional[str]) -> Optional[List[int]]:
    return None if text is None else [int(item) for item in text.split()]


def structure_problems(structure: Optional[ET.Element], variables: Dict[int, ET.Element],
                       form: StructureForm) -> List[str]:
    """ModelStructure against `variables` (by index or value reference, in ModelVariables' order):
    every output once, in order, with dependencies on inputs, and the initial unknowns exactly the
    outputs with initial approx or calculated and the calculated parameters, depending on knowns.
    The key attribute of every unknown is required by the schema (checked by ``validate``)."""
    if structure is None:
        return ["no ModelStructure"]
    problems = []

    def causality(key):
        return variables[key].get("causality", "local")

    def is_known_at_initialization(key):
        holder = next(iter(variables[key]), None) if form.start_in_type else variables[key]
        return causality(key) in ("input", "parameter", "independent") or \
            (holder is not None and holder.get("start") is not None)

    expected = {
        form.outputs: [k for k in variables if causality(k) == "output"],
        form.initial_unknowns: [k for k in variables if causality(k) == "calculatedParameter" or (
            causality(k) == "output" and variables[k].get("initial", "calculated") in ("approx", "calculated"))],
    }
    knowns = {form.outputs: lambda k: causality(k) == "input", form.initial_unknowns: is_known_at_initialization}
    for section, wanted in expected.items():
        unknowns = structure.findall(section)
        listed = [int(u.attrib[form.key]) for u in unknowns]
        if listed != wanted:
            missing = [variables[k].attrib["name"] for k in wanted if k not in listed]
            extra = [str(k) for k in listed if k not in wanted]
            problems.append(f"ModelStructure/{section.split('/')[0]} must list {len(wanted)} variables in "
                            f"{form.key} order" + (f"; missing {', '.join(missing[:5])}" if missing else "")
                            + (f"; not expected: {form.key} {', '.join(extra[:5])}" if extra else ""))
        for unknown in unknowns:
            problems += _dependency_problems(section.split("/")[0], unknown, variables, form.key, knowns[section])
    return problems


def _dependency_problems(section: str, unknown: ET.Element, variables: Dict[int, ET.Element], key: str,
                         is_known: Callable[[int], bool]) -> List[str]:
    number = int(unknown.attrib[key])
    name = variables[number].get("name") if number in variables else f"{key} {number}"
    try:
        dependencies = _numbers(unknown.get("dependencies"))
    except ValueError:
        return [f"{section} {name}: dependencies {unknown.get('dependencies')!r} are not numbers"]
    kinds = unknown.get("dependenciesKind")
    if dependencies is None:
        return [] if kinds is None else [f"{section} {name}: dependenciesKind without dependencies"]
    problems = []
    if kinds is not None and len(kinds.split()) != len(dependencies):
        problems.append(f"{section} {name}: dependencies and dependenciesKind differ in length")
    if dependencies != sorted(set(dependencies)):
        problems.append(f"{section} {name}: dependencies must be ascending without repetition")
    wrong = [k for k in dependencies if k not in variables or not is_known(k)]
    if wrong:
        problems.append(f"{section} {name}: dependency {key} {', '.join(map(str, wrong))} is not "
                        + ("an input" if section in ("Outputs", "Output") else "a known of the initialization"))
    return problems
