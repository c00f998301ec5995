"""One FMU's model description as the co-simulation needs it: read and checked (`read_description`),
its variables' units compared (`units_match`) and its outputs' direct dependencies on inputs
(`output_dependencies`, which `system.plan_system` orders the instances and finds algebraic loops by).
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Dict, Optional, Set

from fmpy import read_model_description
from fmpy.model_description import ModelDescription, ModelVariable

from ..errors import ConfigurationError
from .fmi3_elements import element_view


def read_description(instance: str, path: Path) -> ModelDescription:
    """Read and check one FMU's model description (FMI 2.0, or FMI 3.0 split into elements:
    `fmi3_elements.element_view`); every failure is one ConfigurationError line."""
    path = Path(path)
    if not path.is_file():
        raise ConfigurationError(f"FMU file of instance '{instance}' not found: {path}")
    try:
        md = read_model_description(path, validate=True)
    except zipfile.BadZipFile:
        raise ConfigurationError(f"{path} (instance '{instance}') is not an FMU: not a zip archive") from None
    except KeyError:
        raise ConfigurationError(f"{path} (instance '{instance}') is not an FMU: "
                                 f"no modelDescription.xml in the archive") from None
    except Exception as e:  # XML syntax, schema or fmpy's own validation
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigurationError(f"{path} (instance '{instance}') has an invalid modelDescription.xml: "
                                 f"{first}") from None
    if not str(md.fmiVersion).startswith(("2.", "3.")):
        raise ConfigurationError(f"{path} (instance '{instance}') is FMI {md.fmiVersion}; FMI 2.0 or 3.0 is needed")
    if md.coSimulation is None:
        raise ConfigurationError(f"{path} (instance '{instance}') does not support co-simulation")
    return element_view(md) if str(md.fmiVersion).startswith("3.") else md


def variable_unit(variable: ModelVariable) -> Optional[str]:
    """The variable's unit, or that of its declared type; None without one."""
    if variable.unit:
        return variable.unit
    declared = variable.declaredType
    return getattr(declared, "unit", None) if declared is not None else None


def _unit_signature(md: ModelDescription, unit: str):
    for definition in md.unitDefinitions:
        if definition.name == unit and definition.baseUnit is not None:
            b = definition.baseUnit
            return (b.kg, b.m, b.s, b.A, b.K, b.mol, b.cd, b.rad, float(b.factor), float(b.offset))
    return None


def units_match(md_a: ModelDescription, unit_a: Optional[str],
                md_b: ModelDescription, unit_b: Optional[str]) -> bool:
    """Equal names, or both defined with the same base unit; a side without a unit is not checked."""
    if not unit_a or not unit_b or unit_a == unit_b:
        return True
    sig_a, sig_b = _unit_signature(md_a, unit_a), _unit_signature(md_b, unit_b)
    return sig_a is not None and sig_a == sig_b


def output_dependencies(md: ModelDescription) -> Dict[str, Set[str]]:
    """Output name -> names of the inputs it depends on directly (absent attribute: all inputs)."""
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    dependencies: Dict[str, Set[str]] = {}
    listed = {u.variable.name: u for u in md.outputs}
    for v in md.modelVariables:
        if v.causality != "output":
            continue
        unknown = listed.get(v.name)
        if unknown is None or unknown.dependencies is None:
            dependencies[v.name] = set(inputs)
        else:
            dependencies[v.name] = {d.name for d in unknown.dependencies if d.name in inputs}
    return dependencies
