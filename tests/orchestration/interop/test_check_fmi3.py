"""flexarm check on FMI 3.0 FMUs: the project's pass every check; broken copies fail the checks they break."""
import xml.etree.ElementTree as ET
import zipfile

import pytest

from flexarm.orchestration.interop.check import CHECKS, FAIL, NA, OK, SKIP, check_fmus, format_report, passed
from flexarm.orchestration.interop.check.fmi3_rules import fmi3_model_description_problems

STEPPING = ("c-host", "simulate", "lifecycle", "var-step", "state")


def _xml(fmu) -> bytes:
    with zipfile.ZipFile(fmu) as archive:
        return archive.read("modelDescription.xml")


def _variable(root, name):
    return next(v for v in root.find("ModelVariables") if v.get("name") == name)


def _output(root, name):
    vr = _variable(root, name).get("valueReference")
    return next(u for u in root.find("ModelStructure").iter("Output") if u.get("valueReference") == vr)


def _broken_copy(fmu, path, change=None, drop=()):
    """A copy of `fmu` at `path` whose modelDescription went through `change(root)`, without the entries `drop`."""
    root = ET.fromstring(_xml(fmu))
    if change is not None:
        change(root)
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            if item.filename not in drop:
                data = ET.tostring(root) if item.filename == "modelDescription.xml" else source.read(item)
                target.writestr(item, data)
    return path


def test_every_check_passes_on_the_fmi3_fmus(fmu3_dir):
    results = check_fmus(list(fmu3_dir.values()), stop_time=0.01)
    report = format_report(results)
    assert passed(results), report
    for row in results.values():
        assert row["validate"].status == row["fmi"].status == row["state"].status == OK, report
        assert row["lifecycle"].status == row["var-step"].status == row["simulate"].status == OK, report
        assert row["c-host"].status in (OK, SKIP), report
    assert results[fmu3_dir["TipTrajectory"]]["deps"].status == NA      # no inputs
    assert {results[fmu3_dir[m]]["deps"].status for m in ("FlexibleArm", "NNTipController")} == {OK}


def test_project_fmi3_fmus_follow_the_fmi3_rules(fmu3_dir):
    for model, fmu in fmu3_dir.items():
        assert fmi3_model_description_problems(_xml(fmu)) == [], model


def _drop_unit(root):
    del _variable(root, "tau").attrib["unit"]


def _dependency_on_an_output(root):
    _output(root, "e").set("dependencies", _variable(root, "tau").get("valueReference"))


def _forgotten_output(root):
    structure = root.find("ModelStructure")
    structure.remove(_output(root, "V_norm"))


def _short_start(root):
    _variable(root, "Kp").set("start", "160.0")


def _continuous_integer(root):
    _variable(root, "W_norm").tag = "Int32"          # still variability continuous


@pytest.mark.parametrize("change, problem", [
    (_drop_unit, "tau: a Float64 variable without unit"),
    (_dependency_on_an_output, "Output e: dependency valueReference"),
    (_forgotten_output, "ModelStructure/Output must list 4 variables in valueReference order; missing V_norm"),
    (_short_start, "Kp: 1 start values for 2 elements"),
    (_continuous_integer, "W_norm: only Float32 or Float64 variables can be continuous, not Int32"),
])
def test_broken_fmi3_model_descriptions_are_caught(fmu3_dir, change, problem):
    root = ET.fromstring(_xml(fmu3_dir["NNTipController"]))
    change(root)
    problems = fmi3_model_description_problems(ET.tostring(root))
    assert any(problem in p for p in problems), problems


def test_broken_fmi3_fmus_fail_the_checks(fmu3_dir, tmp_path):
    """An undeclared feedthrough fails ``deps`` (the check sets one element of an array), a missing
    unit ``fmi``; an FMU whose inner binary is missing fails every check that runs it."""
    def hide_feedthrough(root):
        _output(root, "e").set("dependencies", "")
        _output(root, "e").attrib.pop("dependenciesKind")
    hidden = _broken_copy(fmu3_dir["NNTipController"], tmp_path / "Hidden.fmu", hide_feedthrough)
    no_unit = _broken_copy(fmu3_dir["TipTrajectory"], tmp_path / "NoUnit.fmu",
                           lambda root: _variable(root, "y_d").attrib.pop("unit"))
    no_binary = _broken_copy(fmu3_dir["TipTrajectory"], tmp_path / "NoBinary.fmu",
                             drop=("binaries/x86_64-linux/pythonfmu3-export.so",))
    results = check_fmus([hidden, no_unit, no_binary], stop_time=0.01)
    report = format_report(results)
    assert not passed(results)
    assert results[hidden]["fmi"].status == OK
    assert results[hidden]["deps"].status == FAIL and "e[1] changes with y[1]" in results[hidden]["deps"].detail
    assert results[no_unit]["fmi"].status == FAIL and "y_d: a Float64 variable without unit" in \
        results[no_unit]["fmi"].detail
    row = results[no_binary]
    assert row["validate"].status == row["fmi"].status == OK, report
    assert {row[name].status for name in STEPPING if row[name].status != SKIP} == {FAIL}, report
    assert list(row) == list(CHECKS)

