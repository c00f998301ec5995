"""SSP export: the package's content and schema, fmpy's simulate_ssp against flexarm run, and the
package read back as a system of the orchestrator."""
import argparse
import zipfile
from xml.etree.ElementTree import fromstring, tostring

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd
from fmpy.util import read_csv

from flexarm.orchestration.cli.export_ssp import add_subcommand
from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.progress import progress_for
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.interop.ssp import (
    NS,
    SSD_NAME,
    read_ssp_system,
    simulate_with_fmpy,
    write_ssp,
)

STEP = 1e-4
#: A gentler loop than the paper's gains (small gains, boundary layer instead of sgn), so that a short
#: run stays smooth and results can be compared sample by sample; the package must carry these values.
GENTLE = (("controller.Kp[1]", "2"), ("controller.Kp[2]", "2"), ("controller.E", "5"), ("controller.Q", "5"),
          ("controller.phi", "0.1"))


@pytest.fixture(scope="module")
def case2(fmu_dir, tmp_path_factory):
    scenario = make_scenario(2, "proposed", 0.8, stop_time=0.5)
    return scenario, write_ssp(scenario, fmu_dir, tmp_path_factory.mktemp("ssp") / "case2.ssp")


def test_package_holds_the_fmus_and_a_valid_system_description(case2, fmu_dir):
    scenario, ssp = case2
    with zipfile.ZipFile(ssp) as archive:
        assert archive.namelist() == [SSD_NAME, "resources/FlexibleArm.fmu", "resources/NNTipController.fmu",
                                      "resources/TipTrajectory.fmu"]
        assert archive.read("resources/FlexibleArm.fmu") == fmu_dir["FlexibleArm"].read_bytes()
    ssd = read_ssd(str(ssp))            # validates against the SSP 1.0 schema
    components = {c.name: c for c in ssd.system.elements}
    assert set(components) == {"trajectory", "controller", "plant"}
    kinds = {k.name: k.kind for k in components["controller"].connectors}
    assert sum(kind == "input" for kind in kinds.values()) == 10 and kinds["tau[2]"] == kinds["W_norm"] == "output"
    assert len(ssd.system.connections) == 12
    bound = {p.name: p.value for b in components["plant"].parameterBindings for s in b.parameterValues
             for p in s.parameters}
    assert bound == {"m_p": "0.01", "J_p": "0.0005", "damping": "0.6", "alpha": "0.8"}
    assert "rad" in {u.name for u in ssd.units}


def test_package_is_reproducible(case2, fmu_dir, tmp_path):
    scenario, ssp = case2
    assert write_ssp(scenario, fmu_dir, tmp_path / "again.ssp").read_bytes() == ssp.read_bytes()


def test_package_read_back_is_the_scenario_system(case2, fmu_dir, tmp_path):
    scenario, ssp = case2
    system = read_ssp_system(ssp, tmp_path / "unzipped")
    assert (system.stop_time, system.step, system.master, system.output_interval) == (0.5, STEP, "implicit", 1e-3)
    assert system.scenario == {"case": "2", "controller": "proposed", "alpha": "0.8"}
    from_ssp, direct = plan_system(system.spec), plan_system(scenario.system(fmu_dir))
    assert sorted(from_ssp.columns) == sorted(direct.columns)
    assert [u.name for u in from_ssp.units] == [u.name for u in direct.units]
    for a, b in zip(from_ssp.units, direct.units):
        assert [(v.name, value) for v, value in a.values] == [(v.name, value) for v, value in b.values]
        assert [v.name for v, _ in a.inputs] == [v.name for v, _ in b.inputs]


class _Rows:
    def begin(self, columns, constants):
        self.columns, self.rows = list(columns), []

    def row(self, time, values):
        self.rows.append([time, *values])


def _simulate(plan, stop_time):
    sink = _Rows()
    outcome = master.simulate(plan, master="jacobi", stop_time=stop_time, step=STEP, output_interval=None, sink=sink,
                              progress=progress_for(0.0, stop_time, "test", True), stop=master.StopRequest())
    assert outcome.status == master.COMPLETED
    return {name: np.array(sink.rows)[:, k + 1] for k, name in enumerate(sink.columns)}


def test_orchestrator_runs_the_package_like_the_scenario(case2, fmu_dir, tmp_path):
    scenario, ssp = case2
    from_ssp = _simulate(plan_system(read_ssp_system(ssp, tmp_path / "unzipped").spec), 20 * STEP)
    direct = _simulate(plan_system(scenario.system(fmu_dir)), 20 * STEP)
    assert from_ssp.keys() == direct.keys()
    for name in direct:
        np.testing.assert_array_equal(from_ssp[name], direct[name], err_msg=name)


def test_fmpy_simulate_ssp_matches_flexarm_run(fmu_dir, tmp_path):
    stop = 0.05
    scenario = make_scenario(1, "proposed", stop_time=stop, master="jacobi", output_interval=STEP, overrides=GENTLE)
    ssp = write_ssp(scenario, fmu_dir, tmp_path / "gentle.ssp")
    assert run_scenario(scenario, tmp_path / "run", fmus=fmu_dir)["status"] == "completed"
    ours = read_csv(str(tmp_path / "run" / RESULTS_CSV))
    theirs = simulate_with_fmpy(ssp)
    # fmpy adds up the steps, so it may take one more; each of its rows is labelled with the time
    # before its step: row k holds the values at t_{k+1}, our row k + 1
    assert len(theirs) in (len(ours) - 1, len(ours))
    np.testing.assert_allclose(theirs["time"][:len(ours) - 1], ours["time"][:-1], atol=1e-12)
    n = len(ours) - 1
    # fmpy starts every connector at 0: its first two rows differ by design (module docstring)
    for name in ("plant.y[1]", "plant.y[2]", "plant.d[2]", "controller.e[1]", "controller.e[2]", "controller.tau[1]",
                 "controller.tau[2]", "controller.W_norm"):
        expected, actual = ours[name][3:n + 1], theirs[name][2:n]
        tolerance = 0.01 * max(np.ptp(expected), 1e-3)
        assert np.max(np.abs(actual - expected)) <= tolerance, name


def _with_ssd(ssp, path, change):
    root = fromstring(zipfile.ZipFile(ssp).read(SSD_NAME))
    change(root)
    with zipfile.ZipFile(ssp) as source, zipfile.ZipFile(path, "w") as target:
        for item in source.infolist():
            target.writestr(item, tostring(root) if item.filename == SSD_NAME else source.read(item))
    return path


def _transformed_connection(root):
    connection = root.find(f".//{{{NS['ssd']}}}Connection")
    connection.append(fromstring(f'<ssc:LinearTransformation xmlns:ssc="{NS["ssc"]}" factor="2.0"/>'))


def _foreign_source(root):
    root.find(f".//{{{NS['ssd']}}}Component").set("source", "../outside.fmu")


@pytest.mark.parametrize("change, message", [
    (_transformed_connection, "has a transformation, which is not supported"),
    (_foreign_source, "which is not a file in the package"),
])
def test_what_the_orchestrator_cannot_run_is_a_configuration_error(case2, tmp_path, change, message):
    _, ssp = case2
    broken = _with_ssd(ssp, tmp_path / "broken.ssp", change)
    with pytest.raises(ConfigurationError, match=message):
        read_ssp_system(broken, tmp_path / "unzipped")


def test_unreadable_packages_are_configuration_errors(tmp_path):
    with pytest.raises(ConfigurationError, match="not found"):
        read_ssp_system(tmp_path / "missing.ssp", tmp_path)
    (tmp_path / "text.ssp").write_text("not a zip")
    with pytest.raises(ConfigurationError, match="is not a readable SSP 1.0 package"):
        read_ssp_system(tmp_path / "text.ssp", tmp_path)


def test_export_command(fmu_dir, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_subcommand(parser.add_subparsers(dest="command"))
    fmus = next(iter(fmu_dir.values())).parent
    args = parser.parse_args(["export-ssp", "--case", "1", "--controller", "lewis", "--stop-time", "2",
                              "--fmus", str(fmus), "--out", str(tmp_path / "lewis.ssp")])
    assert args.handler(args) == 0
    assert "case1_lewis_alpha1: wrote" in capsys.readouterr().out
    assert read_ssp_system(tmp_path / "lewis.ssp", tmp_path / "unzipped").stop_time == 2.0
