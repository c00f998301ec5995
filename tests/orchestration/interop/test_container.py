"""The closed-loop FMU on our own master: valid, its variables in place, any host step landing exactly,
the results of flexarm run, a discard with its reason, exact state rollback, flexarm check and a C host."""
import argparse
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard
from fmpy.util import read_csv
from fmpy.validation import validate_fmu

from flexarm.orchestration.cli.export_fmu import add_subcommand
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.interop.c_host import compile_c_host, host_rows, run_c_host
from flexarm.orchestration.interop.check import FmpyInstance, check_fmus, model_description_problems, passed
from flexarm.orchestration.interop.container import write_container_fmu

STEP = 1e-4
STOP = 0.03
#: Host step sequences whose points lie on the grid of 1e-4 s (the last one varies).
ON_GRID = {"1e-4": [1e-4] * 300, "1e-3": [1e-3] * 30, "0.01": [0.01] * 3,
           "varying": [1e-4, 3e-4, 2e-4, 1e-3, 4e-4] * 15}
OUTPUTS = ("y[1]", "y[2]", "tau[1]", "tau[2]", "e[2]", "d[2]", "W_norm", "y_d[2]")
COLUMNS = ("plant.y[1]", "plant.y[2]", "controller.tau[1]", "controller.tau[2]", "controller.e[2]", "plant.d[2]",
           "controller.W_norm", "trajectory.y_d[2]")


def _scenario(**options):
    """Case 1, the proposed controller at alpha = 0: bounded under the implicit master (issue target 3)."""
    return make_scenario(1, "proposed", 0.0, stop_time=STOP, step=STEP, **options)


@pytest.fixture(scope="module")
def closed_loop(fmu_dir, tmp_path_factory):
    return write_container_fmu(_scenario(), fmu_dir, tmp_path_factory.mktemp("closed_loop") / "ClosedLoop.fmu")


@pytest.fixture(scope="module")
def flexarm_run(fmu_dir, tmp_path_factory):
    """flexarm run at the same settings, a row every step: {time rounded to 1e-9 s: row}."""
    out = tmp_path_factory.mktemp("run")
    assert run_scenario(_scenario(output_interval=STEP), out, fmus=fmu_dir)["status"] == "completed"
    rows = read_csv(str(out / RESULTS_CSV))
    return {round(float(r["time"]), 9): np.array([r[c] for c in COLUMNS]) for r in rows}


def _step_through(fmu: FmpyInstance, sizes, outputs=OUTPUTS, t=0.0):
    """Step from t by `sizes`; [(host point, outputs)]."""
    vrs = [fmu.vr(name) for name in outputs]
    points = []
    for h in sizes:
        fmu.slave.doStep(t, h)
        t += h
        points.append((t, np.array(fmu.slave.getReal(vrs))))
    return points


def test_closed_loop_fmu_is_valid_and_complete(closed_loop, fmu_dir):
    assert validate_fmu(str(closed_loop)) == []
    with zipfile.ZipFile(closed_loop) as archive:
        names = archive.namelist()
        assert model_description_problems(archive.read("modelDescription.xml")) == []
    assert {"binaries/linux64/ClosedLoop.so", "binaries/linux64/pythonfmu-export.so", "resources/closed_loop.json",
            "resources/nested/FlexibleArm.fmu", "resources/nested/NNTipController.fmu",
            "resources/nested/TipTrajectory.fmu"} <= set(names)
    copy = "resources/flexarm_ClosedLoop_0_1_0/"
    assert {copy + "orchestration/cosim/implicit_master.py", copy + "fmus/base/slave.py",
            copy + "orchestration/interop/closed_loop_slave.py"} <= set(names)
    assert not [n for n in names if n.startswith(copy + "orchestration/engines")]

    md = read_model_description(str(closed_loop))
    assert md.coSimulation.canHandleVariableCommunicationStepSize and md.coSimulation.canGetAndSetFMUstate
    assert md.coSimulation.canSerializeFMUstate
    variables = {v.name: v for v in md.modelVariables}
    for name in ("y[1]", "y[2]", "y_d[1]", "y_d[2]", "tau[1]", "tau[2]", "e[1]", "e[2]", "d[1]", "d[2]", "tip_x"):
        assert variables[name].causality == "output", name
    gains = {v.name: float(v.start) for v in read_model_description(str(fmu_dir["NNTipController"])).modelVariables
             if v.name in ("Kp[1]", "E")}
    starts = {name: float(variables[name].start) for name in ("m_p", "J_p", "damping", "alpha", "Kp[1]", "E")}
    assert starts == {"m_p": 0.0, "J_p": 0.0, "damping": 0.2, "alpha": 0.0, **gains} and len(gains) == 2
    assert variables["y[1]"].unit == "rad" and variables["h"].type == "Integer"
    assert float(md.defaultExperiment.stopTime) == STOP and float(md.defaultExperiment.stepSize) == 1e-3


@pytest.mark.parametrize("sequence", sorted(ON_GRID))
def test_host_steps_on_the_grid_give_flexarm_run(closed_loop, flexarm_run, tmp_path, sequence):
    """Any host step whose points lie on the case's 1e-4 s grid: the results of flexarm run (same
    master and step), to 1e-9 rad (the internal steps are the same calls, so in fact bit for bit)."""
    with FmpyInstance(closed_loop, tmp_path) as fmu:
        fmu.initialize()
        points = _step_through(fmu, ON_GRID[sequence])
    assert points[-1][0] == pytest.approx(STOP, abs=1e-12)
    for t, values in points:
        np.testing.assert_allclose(values, flexarm_run[round(t, 9)], rtol=0, atol=1e-9)


def test_off_grid_host_steps_land_exactly(closed_loop, fmu_dir, tmp_path):
    """Host points off the grid (1.5e-4 s, 3.7e-5 s): the last internal step is shorter and ends at
    the host's point, where the trajectory FMU is: its outputs are those of the trajectory alone
    simulated to the same points."""
    sizes = [1.5e-4] * 40 + [3.7e-5] * 30
    with FmpyInstance(closed_loop, tmp_path) as fmu:
        fmu.initialize()
        points = _step_through(fmu, sizes, outputs=("y_d[1]", "y_d[2]", "y[2]"))
    with FmpyInstance(fmu_dir["TipTrajectory"], tmp_path) as alone:
        alone.initialize()
        reference = _step_through(alone, sizes, outputs=("y_d[1]", "y_d[2]"))
    for (t, values), (t_alone, expected) in zip(points, reference):
        assert t == t_alone
        np.testing.assert_allclose(values[:2], expected, rtol=0, atol=1e-12)
    assert abs(points[-1][1][2]) < 10 and np.ptp([v[2] for _, v in points]) > 0.0


def test_state_rolls_back_exactly(closed_loop, tmp_path):
    """fmi2GetFMUstate / fmi2SetFMUstate, and the serialized state set into another instance: the
    same steps again give the same outputs bit for bit."""
    sizes = [1e-3] * 5 + [2.5e-4] * 4
    with FmpyInstance(closed_loop, tmp_path, "first") as fmu:
        fmu.initialize()
        _step_through(fmu, [1e-3] * 10)
        state = fmu.slave.getFMUstate()
        serialized = fmu.slave.serializeFMUstate(state)
        first = _step_through(fmu, sizes, t=0.01)
        fmu.slave.setFMUstate(state)
        again = _step_through(fmu, sizes, t=0.01)
        fmu.slave.freeFMUstate(state)
    with FmpyInstance(closed_loop, tmp_path, "second") as other:
        other.initialize()
        restored = other.slave.deSerializeFMUstate(serialized)
        other.slave.setFMUstate(restored)
        other.slave.freeFMUstate(restored)
        elsewhere = _step_through(other, sizes, t=0.01)
    for (_, a), (_, b), (_, c) in zip(first, again, elsewhere):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert not np.array_equal(first[0][1], first[-1][1])


def test_divergence_is_a_discard_with_its_reason(fmu_dir, tmp_path):
    """Lewis's law on case 1 under the Jacobi master diverges in its first steps (issue 16): the
    nested discard reaches the host as fmi2Discard, its reason in the log; the FMU refuses to step
    on, until an earlier state is set."""
    scenario = make_scenario(1, "lewis", stop_time=STOP, step=STEP, master="jacobi")
    fmu_path = write_container_fmu(scenario, fmu_dir, tmp_path / "Diverging.fmu")
    with FmpyInstance(fmu_path, tmp_path) as fmu:
        fmu.initialize()
        start = fmu.slave.getFMUstate()
        t = 0.0
        with pytest.raises(FMICallException) as raised:
            while t < STOP:
                fmu.slave.doStep(t, 1e-3)
                t += 1e-3
        assert raised.value.status == fmi2Discard and t < 0.002
        discards = [text for status, _, text in fmu.messages if status == fmi2Discard]
        assert "the closed loop stopped at t = " in discards[-1] and "returned fmi2Discard from fmi2DoStep" in discards[-1]
        assert "diverged" in discards[-1]
        with pytest.raises(FMICallException) as again:
            fmu.slave.doStep(t, 1e-3)
        assert again.value.status == fmi2Discard and "set an earlier FMU state" in fmu.messages[-1][2]
        fmu.slave.setFMUstate(start)
        fmu.slave.freeFMUstate(start)
        fmu.slave.doStep(0.0, 1e-5)                  # before the divergence: steps again


def test_parameters_reach_the_plant(closed_loop):
    result = simulate_fmu(str(closed_loop), stop_time=0.005, output_interval=1e-3, start_values={"alpha": 0.5},
                          output=["y[2]", "theta[2]", "d[2]"])
    # y = theta + alpha d / l with l = 0.5 m
    np.testing.assert_allclose(result["y[2]"], result["theta[2]"] + 0.5 * result["d[2]"] / 0.5, rtol=1e-12,
                               atol=1e-15)
    assert np.ptp(result["d[2]"]) > 0.0


def test_step_control_cannot_be_packed(fmu_dir, tmp_path):
    with pytest.raises(ConfigurationError, match="fixed step"):
        write_container_fmu(_scenario(step_tolerance=1e-3), fmu_dir, tmp_path / "x.fmu")


@pytest.mark.slow
def test_closed_loop_fmu_passes_flexarm_check(closed_loop):
    results = check_fmus([closed_loop], stop_time=0.004)
    assert passed(results), results
    row = results[closed_loop]
    for check in ("validate", "fmi", "c-host", "simulate", "lifecycle", "var-step", "state"):
        assert row[check].status == "ok", (check, row[check])


@pytest.mark.slow
def test_closed_loop_fmu_in_the_c_host(closed_loop, flexarm_run, tmp_path):
    """Our loader starts Python in a host without it, and the nested FMUs run in that interpreter:
    two runs (fmi2Reset between them) give the results of flexarm run."""
    host = compile_c_host(tmp_path)
    if host is None:
        pytest.skip("no C compiler to build the test host")
    unzip = tmp_path / "unzip"
    zipfile.ZipFile(closed_loop).extractall(unzip)
    md = read_model_description(str(closed_loop))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    result = run_c_host(host, unzip, md, 0.0, 1e-3, 20, 2, [], [vrs[name] for name in OUTPUTS], timeout=300)
    assert result.returncode == 0, result.stderr
    rows = host_rows(result)
    assert len(rows) == 2 * 21
    for run, t, *values in rows:
        np.testing.assert_allclose(values, flexarm_run[round(t, 9)], rtol=0, atol=1e-9)


def test_export_command(fmu_dir, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_subcommand(parser.add_subparsers(dest="command"))
    fmus = next(iter(fmu_dir.values())).parent
    args = parser.parse_args(["export-fmu", "--case", "1", "--controller", "proposed", "--stop-time", "1",
                              "--master", "gauss-seidel", "--fmus", str(fmus), "--out", str(tmp_path / "ClosedLoop.fmu")])
    assert args.handler(args) == 0
    assert "master gauss-seidel, internal step 0.0001 s" in capsys.readouterr().out
    md = read_model_description(str(tmp_path / "ClosedLoop.fmu"))
    assert float(md.defaultExperiment.stopTime) == 1.0 and "master gauss-seidel" in md.description
