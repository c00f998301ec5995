"""The closed loop as one FMU on fmpy's container: valid, its variables in place, and `fmpy simulate`
of it matches flexarm run."""
import argparse
import json
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.util import read_csv
from fmpy.validation import validate_fmu

from flexarm.orchestration.cli.export_fmu import add_subcommand
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.interop.check import FmpyInstance, check_fmus, model_description_problems, passed
from flexarm.orchestration.interop.container import power_of_two_step, write_container_fmu

STEP = 2.0 ** -14
#: A gentler loop than the paper's gains (small gains, boundary layer instead of sgn), so that a short
#: run stays smooth and results can be compared sample by sample; the FMU must carry these values.
GENTLE = (("controller.Kp[1]", "2"), ("controller.Kp[2]", "2"), ("controller.E", "5"), ("controller.Q", "5"),
          ("controller.phi", "0.1"))


@pytest.fixture(scope="module")
def case2_lewis(fmu_dir, tmp_path_factory):
    scenario = make_scenario(2, "lewis")
    return write_container_fmu(scenario, fmu_dir, tmp_path_factory.mktemp("container") / "ClosedLoop.fmu")


@pytest.fixture(scope="module")
def gentle(fmu_dir, tmp_path_factory):
    scenario = make_scenario(1, "proposed", stop_time=400 * STEP, step=STEP, master="jacobi", output_interval=STEP,
                             overrides=GENTLE)
    return scenario, write_container_fmu(scenario, fmu_dir, tmp_path_factory.mktemp("gentle") / "ClosedLoop.fmu")


def test_power_of_two_step():
    assert power_of_two_step(1e-4) == 2.0 ** -14 and power_of_two_step(2.0 ** -10) == 2.0 ** -10
    with pytest.raises(ConfigurationError):
        power_of_two_step(0.0)


def test_closed_loop_fmu_is_valid_and_complete(case2_lewis):
    assert validate_fmu(str(case2_lewis)) == []
    with zipfile.ZipFile(case2_lewis) as archive:
        names = archive.namelist()
        xml = archive.read("modelDescription.xml")
        configuration = json.loads(archive.read("resources/container.json"))
    assert model_description_problems(xml, container=True) == []
    assert not [n for n in names if n.endswith(".zip")]                      # no stray archive
    assert [n for n in names if n.startswith("binaries/")] == ["binaries/linux64/container_fmu.so"]
    assert "resources/FlexibleArm/binaries/linux64/FlexibleArm.so" in names
    assert {c["variableType"] for c in configuration["connections"]} == {"Float64"}
    assert configuration["parallelDoStep"] is False and configuration["fixedStepSize"] == 2.0 ** -14

    md = read_model_description(str(case2_lewis))
    variables = {v.name: v for v in md.modelVariables}
    assert variables["time"].valueReference == 0 and variables["time"].causality == "independent"
    assert min(v.valueReference for v in md.modelVariables if v.name != "time") == 1
    for name in ("y[1]", "y[2]", "y_d[1]", "y_d[2]", "tau[1]", "tau[2]", "e[1]", "e[2]", "d[1]", "d[2]"):
        assert variables[name].causality == "output", name
    starts = {name: float(variables[name].start) for name in ("m_p", "J_p", "damping", "alpha", "Kv[1]", "F", "Zm")}
    assert starts == {"m_p": 0.01, "J_p": 0.0005, "damping": 0.6, "alpha": 1.0, "Kv[1]": 10.0, "F": 1000.0, "Zm": 1000.0}
    assert variables["y[1]"].unit == "rad" and variables["y[1]"].displayUnit == "deg"
    assert float(md.defaultExperiment.stopTime) == 20.0 and float(md.defaultExperiment.stepSize) == 16 * 2.0 ** -14
    root = ET.fromstring(xml)
    assert root.find("CoSimulation").get("canGetAndSetFMUstate") == "false"


def test_value_references_are_not_shifted(case2_lewis, tmp_path):
    fmu = FmpyInstance(case2_lewis, tmp_path)
    fmu.initialize()
    y_d, e = fmu.vr("y_d[2]"), fmu.vr("e[2]")
    assert fmu.slave.getReal([0, y_d, e]) == [0.0, 1.0, 1.0]        # time, cos 0, y_d - y with the arm at 0
    fmu.slave.doStep(0.0, 4 * 2.0 ** -14)
    assert fmu.slave.getReal([0])[0] == 4 * 2.0 ** -14
    fmu.close()


def test_fmpy_simulate_matches_flexarm_run(gentle, fmu_dir, tmp_path):
    scenario, fmu = gentle
    assert run_scenario(scenario, tmp_path / "run", fmus=fmu_dir)["status"] == "completed"
    ours = read_csv(str(tmp_path / "run" / RESULTS_CSV))
    theirs = simulate_fmu(str(fmu), stop_time=scenario.stop_time)
    assert len(theirs) == len(ours)
    np.testing.assert_allclose(theirs["time"], ours["time"], rtol=1e-11)
    for mine, column in (("y[1]", "plant.y[1]"), ("y[2]", "plant.y[2]"), ("d[2]", "plant.d[2]"),
                         ("tau[1]", "controller.tau[1]"), ("tau[2]", "controller.tau[2]"), ("e[2]", "controller.e[2]"),
                         ("W_norm", "controller.W_norm"), ("y_d[1]", "trajectory.y_d[1]")):
        tolerance = 0.01 * max(np.ptp(ours[column]), 1e-3)
        assert np.max(np.abs(theirs[mine] - ours[column])) <= tolerance, mine


def test_container_parameters_reach_the_plant(gentle):
    _, fmu = gentle
    result = simulate_fmu(str(fmu), stop_time=100 * STEP, start_values={"alpha": 0.5},
                          output=["y[2]", "theta[2]", "d[2]"])
    # y = theta + alpha d / l with l = 0.5 m
    np.testing.assert_allclose(result["y[2]"], result["theta[2]"] + 0.5 * result["d[2]"] / 0.5, rtol=1e-12, atol=1e-15)
    assert np.ptp(result["d[2]"]) > 0.0


def test_closed_loop_fmu_passes_flexarm_check(gentle):
    _, fmu = gentle
    results = check_fmus([fmu], stop_time=40 * STEP)
    assert passed(results), results
    row = results[fmu]
    assert row["validate"].status == row["fmi"].status == row["lifecycle"].status == row["simulate"].status == "ok"
    assert row["var-step"].status == row["state"].status == "n/a"


def test_export_command(fmu_dir, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_subcommand(parser.add_subparsers(dest="command"))
    fmus = next(iter(fmu_dir.values())).parent
    args = parser.parse_args(["export-fmu", "--case", "1", "--controller", "proposed", "--stop-time", "1",
                              "--fmus", str(fmus), "--out", str(tmp_path / "ClosedLoop.fmu")])
    assert args.handler(args) == 0
    assert "internal step 6.10352e-05 s" in capsys.readouterr().out
    assert float(read_model_description(str(tmp_path / "ClosedLoop.fmu")).defaultExperiment.stopTime) == 1.0
