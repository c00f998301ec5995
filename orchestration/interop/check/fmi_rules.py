"""The FMI 2.0 rules fmpy's validation leaves out, and the project's policy, on a modelDescription
(`model_description_problems`; the ``fmi`` check)."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Callable, List, Mapping, Optional, Set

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
    problems: List[str] = []
    root = ET.fromstring(xml)
    for attribute in GENERATION_ATTRIBUTES:
        if not (root.get(attribute) or "").strip():
            problems.append(f"fmiModelDescription has no {attribute}")
    experiment = root.find("DefaultExperiment")
    if experiment is None or experiment.get("stepSize") is None or experiment.get("stopTime") is None:
        problems.append("no DefaultExperiment with stepSize and stopTime")
    cosim = root.find("CoSimulation")
    if cosim is None:
        return problems + ["no CoSimulation element"]
    if cosim.get("canHandleVariableCommunicationStepSize") != "true":
        problems.append("canHandleVariableCommunicationStepSize must be true")

    units = {u.get("name"): {d.get("name") for d in u.findall("DisplayUnit")}
             for u in root.findall("UnitDefinitions/Unit")}
    variables = root.findall("ModelVariables/ScalarVariable")
    for variable in variables:
        problems += _variable_problems(variable, units)
    problems += _structure_problems(root.find("ModelStructure"), variables)
    return problems


def _variable_problems(variable: ET.Element, units: Mapping[Optional[str], Set[Optional[str]]]) -> List[str]:
    name = variable.get("name")
    causality = variable.get("causality", "local")
    variability = variable.get("variability", "continuous")
    typed = next(iter(variable), None)
    kind = typed.tag if typed is not None else None
    problems = []
    if not (variable.get("description") or "").strip():
        problems.append(f"{name}: no description")
    if (causality, variability) not in _INITIAL:
        return problems + [f"{name}: causality {causality} with variability {variability} is not allowed"]
    if variability == "continuous" and kind != "Real":
        problems.append(f"{name}: only Real variables can be continuous, not {kind}")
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
    if typed is not None and kind == "Real":
        unit = typed.get("unit")
        if not unit:
            problems.append(f"{name}: a Real variable without unit")
        elif unit not in units:
            problems.append(f"{name}: unit {unit} is not defined in UnitDefinitions")
        elif typed.get("displayUnit") and typed.get("displayUnit") not in units[unit]:
            problems.append(f"{name}: display unit {typed.get('displayUnit')} is not defined for unit {unit}")
    return problems


def _indices(text: Optional[str]) -> Optional[List[int]]:
    return None if text is None else [int(item) for item in text.split()]


def _index(unknown: ET.Element) -> int:
    """The index of a ModelStructure Unknown, an attribute the FMI schema requires (and the ``validate``
    check, run before, checks), as is a ScalarVariable's name."""
    return int(unknown.attrib["index"])


def _structure_problems(structure: Optional[ET.Element], variables: List[ET.Element]) -> List[str]:
    if structure is None:
        return ["no ModelStructure"]
    problems = []
    by_index = {i + 1: v for i, v in enumerate(variables)}

    def causality(index):
        return by_index[index].get("causality", "local")

    def is_known_at_initialization(index):
        variable = by_index[index]
        typed = next(iter(variable), None)
        return causality(index) in ("input", "parameter", "independent") or \
            (typed is not None and typed.get("start") is not None)

    expected = {
        "Outputs": [i for i in by_index if causality(i) == "output"],
        "InitialUnknowns": [i for i in by_index if causality(i) == "calculatedParameter" or (
            causality(i) == "output" and by_index[i].get("initial", "calculated") in ("approx", "calculated"))],
    }
    knowns = {"Outputs": lambda i: causality(i) == "input", "InitialUnknowns": is_known_at_initialization}
    for section, wanted in expected.items():
        unknowns = structure.findall(f"{section}/Unknown")
        listed = [_index(u) for u in unknowns]
        if listed != wanted:
            missing = [by_index[i].attrib["name"] for i in wanted if i not in listed]
            extra = [str(i) for i in listed if i not in wanted]
            problems.append(f"ModelStructure/{section} must list {len(wanted)} variables in index order"
                            + (f"; missing {', '.join(missing[:5])}" if missing else "")
                            + (f"; not expected: index {', '.join(extra[:5])}" if extra else ""))
        for unknown in unknowns:
            problems += _dependency_problems(section, unknown, by_index, knowns[section])
    return problems


def _dependency_problems(section: str, unknown: ET.Element, by_index, is_known: Callable[[int], bool]) -> List[str]:
    index = _index(unknown)
    name = by_index[index].get("name") if index in by_index else f"index {index}"
    try:
        dependencies = _indices(unknown.get("dependencies"))
    except ValueError:
        return [f"{section} {name}: dependencies {unknown.get('dependencies')!r} are not indices"]
    kinds = unknown.get("dependenciesKind")
    if dependencies is None:
        return [] if kinds is None else [f"{section} {name}: dependenciesKind without dependencies"]
    problems = []
    if kinds is not None and len(kinds.split()) != len(dependencies):
        problems.append(f"{section} {name}: dependencies and dependenciesKind differ in length")
    if dependencies != sorted(set(dependencies)):
        problems.append(f"{section} {name}: dependencies must be ascending without repetition")
    wrong = [i for i in dependencies if i not in by_index or not is_known(i)]
    if wrong:
        problems.append(f"{section} {name}: dependency index {', '.join(map(str, wrong))} is not "
                        + ("an input" if section == "Outputs" else "a known of the initialization"))
    return problems
