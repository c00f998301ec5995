"""flexarm check: the project's FMUs (FMI 2.0 and 3.0) pass every check; broken copies of a modelDescription
are caught."""
import argparse
import xml.etree.ElementTree as ET
import zipfile

import pytest

from flexarm.orchestration.cli.check import add_subcommand
from flexarm.orchestration.cosim.stopped_by_discard import Stop, discard_stop
from flexarm.orchestration.errors import StepFailed
from flexarm.orchestration.interop.check import (
    CHECKS,
    FAIL,
    NA,
    OK,
    SKIP,
    check_fmus,
    closed_loop_products,
    format_report,
    model_description_problems,
    passed,
)
from flexarm.orchestration.interop.check.fmi3_rules import fmi3_model_description_problems

#: The checks that step the FMU.
STEPPING = ("c-host", "simulate", "lifecycle", "var-step", "state")


def _xml(fmu) -> bytes:
    with zipfile.ZipFile(fmu) as archive:
        return archive.read("modelDescription.xml")


def _variable(root, name):
    return next(v for v in root.iter("ScalarVariable") if v.get("name") == name)


def _index(root, name) -> int:
    return [v.get("name") for v in root.iter("ScalarVariable")].index(name) + 1


def _output_unknown(root, name):
    index = str(_index(root, name))
    return next(u for u in root.find("ModelStructure/Outputs") if u.get("index") == index)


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


def test_project_fmus_follow_the_fmi_rules(fmu_dir):
    for model, fmu in fmu_dir.items():
        assert model_description_problems(_xml(fmu)) == [], model
        root = ET.fromstring(_xml(fmu))
        units = {u.get("name"): u for u in root.iter("Unit")}
        if "rad" in units:
            assert units["rad"].find("DisplayUnit").get("name") == "deg"


def _drop_unit(root):
    del _variable(root, "tau[1]").find("Real").attrib["unit"]


def _dependency_on_an_output(root):
    _output_unknown(root, "e[1]").set("dependencies", str(_index(root, "tau[1]")))


def _calculated_parameter_start(root):
    _variable(root, "W_norm").set("initial", "exact")


def _parameter_computed(root):
    _variable(root, "E").set("initial", "calculated")


def _forgotten_output(root):
    outputs = root.find("ModelStructure/Outputs")
    outputs.remove(_output_unknown(root, "V_norm"))


def _no_author(root):
    del root.attrib["author"]


def _fixed_steps(root):
    root.find("CoSimulation").set("canHandleVariableCommunicationStepSize", "false")


def _unknown_display_unit(root):
    _variable(root, "y[1]").find("Real").set("displayUnit", "grad")


@pytest.mark.parametrize("change, problem", [
    (_drop_unit, "tau[1]: a Real variable without unit"),
    (_dependency_on_an_output, "Outputs e[1]: dependency index"),
    (_calculated_parameter_start, "W_norm: output with initial exact needs a start value"),
    (_parameter_computed, "E: initial calculated is not allowed for a fixed parameter"),
    (_forgotten_output, "ModelStructure/Outputs must list 6 variables in index order; missing V_norm"),
    (_no_author, "fmiModelDescription has no author"),
    (_fixed_steps, "canHandleVariableCommunicationStepSize must be true"),
    (_unknown_display_unit, "y[1]: display unit grad is not defined for unit rad"),
])
def test_broken_model_descriptions_are_caught(fmu_dir, change, problem):
    root = ET.fromstring(_xml(fmu_dir["NNTipController"]))
    change(root)
    problems = model_description_problems(ET.tostring(root))
    assert any(problem in p for p in problems), problems


def test_every_check_passes_on_the_project_fmus(fmu_dir):
    results = check_fmus(list(fmu_dir.values()), stop_time=0.01)
    report = format_report(results)
    assert passed(results), report
    for path, row in results.items():
        assert list(row) == list(CHECKS)
        assert row["validate"].status == row["fmi"].status == row["state"].status == OK, report
        assert row["c-host"].status in (OK, SKIP)
    assert results[fmu_dir["TipTrajectory"]]["deps"].status == NA      # no inputs
    assert report.splitlines()[0].split() == ["FMU", *CHECKS]


def test_undeclared_feedthrough_and_bad_structure_fail_the_check(fmu_dir, tmp_path):
    def hide_feedthrough(root):
        _output_unknown(root, "e[1]").set("dependencies", "")
    hidden = _broken_copy(fmu_dir["NNTipController"], tmp_path / "Hidden.fmu", hide_feedthrough)
    no_unit = _broken_copy(fmu_dir["TipTrajectory"], tmp_path / "NoUnit.fmu",
                           lambda root: _variable(root, "y_d[1]").find("Real").attrib.pop("unit"))
    results = check_fmus([hidden, no_unit], checks=("fmi", "deps"))
    assert not passed(results)
    assert results[hidden]["fmi"].status == OK
    assert results[hidden]["deps"].status == FAIL and "e[1] changes with y[1]" in results[hidden]["deps"].detail
    assert results[no_unit]["fmi"].status == FAIL and "y_d[1]: a Real variable without unit" in \
        results[no_unit]["fmi"].detail
    assert "Hidden.fmu deps: FAIL: undeclared direct dependencies" in format_report(results)


@pytest.fixture(scope="module")
def closed_loop(fmu_dir, tmp_path_factory) -> dict:
    """{file name: path} of `closed_loop_products`."""
    return {p.name: p for p in closed_loop_products(fmu_dir, tmp_path_factory.mktemp("closed_loop"))}


def test_closed_loop_products_and_an_ssp_check(closed_loop):
    assert sorted(closed_loop) == sorted(
        [f"ClosedLoop_case{c}_{k}_alpha1.fmu" for c in (1, 2) for k in ("lewis", "proposed")]
        + [f"case{c}_{k}_alpha1.ssp" for c in (1, 2) for k in ("lewis", "proposed")])
    ssp = closed_loop["case1_proposed_alpha1.ssp"]
    row = check_fmus([ssp], stop_time=0.002)[ssp]
    assert row["validate"].status == row["simulate"].status == OK, row
    assert row["simulate"].stop is None and row["simulate"].detail.startswith("to 0.0019 s (fmpy labels")
    assert {row[name].status for name in CHECKS if name not in ("validate", "simulate")} == {NA}


@pytest.mark.slow
def test_every_closed_loop_fmu_and_ssp_passes(closed_loop):
    """`flexarm check --all` on every paper case's closed-loop FMU and SSP package (short runs)."""
    results = check_fmus(sorted(closed_loop.values()), stop_time=0.002)
    assert passed(results), format_report(results)


def test_a_diverging_paper_case_passes_stopped_by_its_discard(closed_loop):
    """Lewis's weights diverge in the first millisecond of case 1 under fmpy's SSP master: the
    controller discards its step and says why, and the SSP package passes, the report saying where
    and why it stopped. The closed-loop FMU runs the implicit master, which carries the loop past
    that point (issue 16): its checks pass without a stop (its discards: test_container)."""
    fmu, ssp = closed_loop["ClosedLoop_case1_lewis_alpha1.fmu"], closed_loop["case1_lewis_alpha1.ssp"]
    results = check_fmus([fmu, ssp], stop_time=0.002)
    report = format_report(results)
    assert passed(results), report
    row = results[fmu]
    assert {row[name].status for name in ("validate", "fmi", "simulate", "lifecycle")} == {OK}, report
    assert all(row[name].stop is None for name in ("c-host", "simulate", "lifecycle")), report
    stop = results[ssp]["simulate"].stop
    assert stop.instance == "controller" and 0.0 < stop.time < 0.001
    assert f"{ssp.name} simulate: ok: stopped by fmi2Discard of controller at t = " in report


def test_a_discard_with_its_reason_passes_other_failed_steps_fail(failing_fmus):
    """Steps refused from t = 0.02 s: with fmi2Discard and a message every stepping check passes and
    says so; a discard without a message or an fmi2Error fails every stepping check."""
    results = check_fmus(list(failing_fmus.values()), stop_time=0.05)
    report = format_report(results)
    for model, fmu in failing_fmus.items():
        row = results[fmu]
        assert row["validate"].status == row["fmi"].status == row["deps"].status == OK, report
        for name in STEPPING:
            if name == "c-host" and row[name].status == SKIP:
                continue
            if model == "LoggedDiscard":
                assert row[name].status == OK and row[name].stop == Stop(
                    0.02, "LoggedDiscard: the state left its range in the step from t = 0.02 s"), report
            else:
                assert row[name].status == FAIL and row[name].stop is None, report
    failing = {r.detail for name, r in results[failing_fmus["ErrorInStep"]].items() if r.status == FAIL}
    assert failing == {"fmi2DoStep returned fmi2Error; the FMU logged: ErrorInStep: the step from t = 0.02 s fails"}
    failing = {r.detail for name, r in results[failing_fmus["SilentDiscard"]].items() if r.status == FAIL}
    assert failing == {"fmi2DoStep returned fmi2Discard without a reason in the FMU's log"}
    assert not passed(results)
    assert "LoggedDiscard.fmu c-host, simulate, lifecycle, var-step, state: ok: stopped by fmi2Discard at " \
           "t = 0.02 s: LoggedDiscard: the state left its range" in report or results[
               failing_fmus["LoggedDiscard"]]["c-host"].status == SKIP


def test_a_discard_needs_its_reason():
    with pytest.raises(StepFailed, match="fmi2DoStep returned fmi2Error; the FMU logged: diverged"):
        discard_stop(3, [(3, "diverged at t = 0.75 s")], 0.0)
    with pytest.raises(StepFailed, match="without a reason"):
        discard_stop(2, [(0, "stepping")], 0.0)
    assert discard_stop(2, [(1, "a warning"), (2, "left its range")], 0.25) == Stop(0.25, "left its range")


def test_command_exit_status(fmu_dir, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_subcommand(parser.add_subparsers(dest="command"))
    broken = _broken_copy(fmu_dir["TipTrajectory"], tmp_path / "Broken.fmu", _no_author)
    args = parser.parse_args(["check", str(broken), "--stop-time", "0.01"])
    assert args.handler(args) == 1
    assert "Broken.fmu fmi: FAIL: fmiModelDescription has no author" in capsys.readouterr().out
    args = parser.parse_args(["check", str(tmp_path / "missing.fmu")])
    assert args.handler(args) == 2


# ---- FMI 3.0 FMUs --------------------------------------------------------------------------------

def _variable3(root, name):
    return next(v for v in root.find("ModelVariables") if v.get("name") == name)


def _output3(root, name):
    vr = _variable3(root, name).get("valueReference")
    return next(u for u in root.find("ModelStructure").iter("Output") if u.get("valueReference") == vr)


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


def _drop_unit3(root):
    del _variable3(root, "tau").attrib["unit"]


def _dependency_on_an_output3(root):
    _output3(root, "e").set("dependencies", _variable3(root, "tau").get("valueReference"))


def _forgotten_output3(root):
    structure = root.find("ModelStructure")
    structure.remove(_output3(root, "V_norm"))


def _short_start(root):
    _variable3(root, "Kp").set("start", "160.0")


def _continuous_integer(root):
    _variable3(root, "W_norm").tag = "Int32"          # still variability continuous


@pytest.mark.parametrize("change, problem", [
    (_drop_unit3, "tau: a Float64 variable without unit"),
    (_dependency_on_an_output3, "Output e: dependency valueReference"),
    (_forgotten_output3, "ModelStructure/Output must list 4 variables in valueReference order; missing V_norm"),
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
        _output3(root, "e").set("dependencies", "")
        _output3(root, "e").attrib.pop("dependenciesKind")
    hidden = _broken_copy(fmu3_dir["NNTipController"], tmp_path / "Hidden.fmu", hide_feedthrough)
    no_unit = _broken_copy(fmu3_dir["TipTrajectory"], tmp_path / "NoUnit.fmu",
                           lambda root: _variable3(root, "y_d").attrib.pop("unit"))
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



def test_a_model_in_both_versions_gets_two_rows_told_apart(fmu_dir, fmu3_dir):
    fmus = [fmu_dir["TipTrajectory"], fmu3_dir["TipTrajectory"]]
    rows = format_report(check_fmus(fmus, checks=("validate", "fmi"))).splitlines()[1:]
    assert [row.split()[0] for row in rows] == [f"{path.parent.name}/TipTrajectory.fmu" for path in fmus]
    assert fmus[0].parent.name != fmus[1].parent.name
    assert all(row.split()[1:] == ["ok", "ok"] for row in rows)
