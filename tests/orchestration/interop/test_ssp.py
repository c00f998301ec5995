"""SSP export: the package's content, its validity against the SSP 1.0 schemas, the form OMSimulator
reads, fmpy's simulate_ssp against flexarm run (with hooks local to the call), OMSimulator against
flexarm run where OMSimulator is installed, and the package read back as a system of the orchestrator
(also a package written before the scenario annotation moved)."""
import argparse
import re
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from xml.dom import minidom
from xml.etree.ElementTree import fromstring, tostring

import fmpy.ssp
import numpy as np
import pytest
from fmpy import fmi2
from fmpy.ssp import simulation as fmpy_ssp
from fmpy.ssp.ssd import read_ssd
from fmpy.util import read_csv
from lxml import etree

from flexarm.orchestration.cli.export_ssp import add_subcommand
from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.progress import progress_for
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import DEFAULT_MASTER, make_scenario, paper_scenarios
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.interop.ssp import (
    NS,
    SCENARIO_ANNOTATION,
    SSD_NAME,
    FmpyRunLog,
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


#: every kind of package we write: the paper's runs (`flexarm check --all`, `export-ssp`), and one
#: with another step, master and overrides, whose step has no whole-number output interval
WRITTEN = [*paper_scenarios(stop_time=0.5), make_scenario(1, "proposed", stop_time=0.05, step=3e-5, master="jacobi",
                                                           overrides=GENTLE)]
SSP_SCHEMA = Path(fmpy.ssp.__file__).parent / "schema" / "SystemStructureDescription.xsd"


def _ssd(ssp):
    return zipfile.ZipFile(ssp).read(SSD_NAME)


@pytest.mark.parametrize("scenario", WRITTEN, ids=lambda s: f"{s.name}_{s.step:g}")
def test_every_package_we_write_is_valid_against_the_ssp_schemas(scenario, fmu_dir, tmp_path):
    document = etree.fromstring(_ssd(write_ssp(scenario, fmu_dir, tmp_path / "p.ssp")))
    schema = etree.XMLSchema(file=str(SSP_SCHEMA))        # SSP 1.0's, as fmpy ships them
    assert schema.validate(document), schema.error_log
    # SSP 1.0, not a schema rule: a unit attribute names a unit of the file's Units
    defined = {u.get("name") for u in document.iterfind(f"{{{NS['ssd']}}}Units/{{{NS['ssc']}}}Unit")}
    used = {e.get("unit") for e in document.iter() if e.get("unit") is not None}
    assert used and used <= defined, used - defined


@pytest.mark.parametrize("scenario", WRITTEN, ids=lambda s: f"{s.name}_{s.step:g}")
def test_package_carries_the_openmodelica_annotation_in_the_form_omsimulator_reads(scenario, fmu_dir, tmp_path):
    # OMSimulator reads the SSD without namespaces (qualified names as written), as minidom does here
    root = minidom.parseString(_ssd(write_ssp(scenario, fmu_dir, tmp_path / "p.ssp"))).documentElement
    children = [n for n in root.childNodes if n.nodeType == n.ELEMENT_NODE]
    assert {n.tagName for n in children} <= {"ssd:System", "ssd:Enumerations", "ssd:Units", "ssd:DefaultExperiment"}
    assert re.fullmatch("[a-zA-Z][a-zA-Z0-9_]*", root.getAttribute("name"))     # OMSimulator's model names
    assert root.getAttribute("xmlns:oms") == \
        "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
    system = next(n for n in children if n.tagName == "ssd:System")
    annotations = [n for n in system.childNodes if n.nodeType == n.ELEMENT_NODE and n.tagName == "ssd:Annotations"]
    assert len(annotations) == 1
    first = annotations[0].getElementsByTagName("ssc:Annotation")[0]       # the only one OMSimulator reads
    assert first.getAttribute("type") == "org.openmodelica"
    (information,) = first.getElementsByTagName("oms:Annotations")[0].getElementsByTagName("oms:SimulationInformation")
    (fixed_step,) = information.getElementsByTagName("oms:FixedStepMaster")
    assert fixed_step.getAttribute("description") == "oms-ma"
    assert float(fixed_step.getAttribute("stepSize")) == scenario.step
    (experiment,) = (n for n in children if n.tagName == "ssd:DefaultExperiment")
    assert (float(experiment.getAttribute("startTime")), float(experiment.getAttribute("stopTime"))) == \
        (0.0, scenario.stop_time)
    (ours,) = experiment.getElementsByTagName("ssc:Annotation")
    assert ours.getAttribute("type") == SCENARIO_ANNOTATION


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


def _old_style(root):
    """The layout written before the scenario annotation moved: no OpenModelica annotation, the
    scenario annotation directly under the root."""
    system, experiment = root.find(f"{{{NS['ssd']}}}System"), root.find(f"{{{NS['ssd']}}}DefaultExperiment")
    system.remove(system.find(f"{{{NS['ssd']}}}Annotations"))
    annotations = experiment.find(f"{{{NS['ssd']}}}Annotations")
    experiment.remove(annotations)
    root.append(annotations)


def test_package_written_the_old_way_is_read_with_its_settings(case2, tmp_path):
    _, ssp = case2
    old = _with_ssd(ssp, tmp_path / "old.ssp", _old_style)
    root = fromstring(_ssd(old))
    assert root[-1].tag == f"{{{NS['ssd']}}}Annotations" and root.find(f"{{{NS['ssd']}}}System/*"
                                                                         f"[@type='org.openmodelica']") is None
    system = read_ssp_system(old, tmp_path / "unzipped")
    assert (system.stop_time, system.step, system.master, system.output_interval) == (0.5, STEP, DEFAULT_MASTER, 1e-3)
    assert system.scenario == {"case": "2", "controller": "proposed", "alpha": "0.8"}
    assert len(simulate_with_fmpy(old, stop_time=3 * STEP)) in (3, 4)      # the step from the old annotation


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


class _ObservingLog(FmpyRunLog):
    """A run log that records, at every step, whether fmpy's module functions are its own, and can
    make the run fail at a given step."""

    def __init__(self, originals, fail_at=None):
        super().__init__()
        self.originals, self.fail_at, self.steps, self.untouched = originals, fail_at, 0, []

    def step_began(self, component, time):
        super().step_began(component, time)
        self.untouched.append(_fmpy_functions() == self.originals)

    def step_ended(self, component, time):
        super().step_ended(component, time)
        self.steps += 1
        if self.steps == self.fail_at:
            raise RuntimeError("made to fail")


def _fmpy_functions():
    return fmpy_ssp.simulate_ssp, fmpy_ssp.instantiate_fmu, fmpy_ssp.do_step, fmpy_ssp.extract, fmi2.defaultCallbacks


@pytest.fixture
def fmpy_temp_dir(tmp_path, monkeypatch):
    """The directory where fmpy extracts packages and FMUs (tempfile.mkdtemp) during the test."""
    directory = tmp_path / "fmpy_temp"
    directory.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(directory))
    return directory


def test_fmpy_hooks_are_local_to_the_call(case2, fmpy_temp_dir):
    _, ssp = case2
    originals = _fmpy_functions()
    run_log = _ObservingLog(originals)
    assert len(simulate_with_fmpy(ssp, stop_time=3 * STEP, run_log=run_log)) in (3, 4)
    assert run_log.steps >= 9 and all(run_log.untouched)       # the hooks ran; fmpy's module stayed as it is
    assert _fmpy_functions() == originals
    assert list(fmpy_temp_dir.iterdir()) == []


def test_a_failed_fmpy_run_leaves_fmpy_as_it_was_and_nothing_extracted(case2, fmpy_temp_dir):
    _, ssp = case2
    originals = _fmpy_functions()
    run_log = _ObservingLog(originals, fail_at=4)
    with pytest.raises(RuntimeError, match="made to fail"):
        simulate_with_fmpy(ssp, stop_time=10 * STEP, run_log=run_log)
    assert run_log.steps == 4 and all(run_log.untouched)
    assert _fmpy_functions() == originals
    assert list(fmpy_temp_dir.iterdir()) == []
    # the FMUs of the failed run are freed: a new run instantiates them again and completes
    assert len(simulate_with_fmpy(ssp, stop_time=3 * STEP)) in (3, 4)


OMSIMULATOR = shutil.which("OMSimulator")


def _column(path, suffix):
    """The time and the column whose name ends with `suffix` of a CSV result file (OMSimulator names
    a signal model.system.component.variable)."""
    header = Path(path).read_text().splitlines()[0].split(",")
    index = next(i for i, name in enumerate(header) if name.strip('"').endswith(suffix))
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0, index))
    return data[:, 0], data[:, 1]


@pytest.mark.slow
@pytest.mark.skipif(OMSIMULATOR is None, reason="OMSimulator is not installed: it comes with OpenModelica; "
                    "PyPI's omsimulator package downloads its binaries from openmodelica.org when it is built")
def test_omsimulator_runs_the_package_like_flexarm_run(fmu_dir, tmp_path):
    """OMSimulator's fixed-step master (oms-ma) against flexarm run at the same step: they may differ
    by the coupling of an explicit master, which we measure as the difference between our two
    (Gauss-Seidel and Jacobi); OMSimulator must agree with ours to within twice that."""
    stop, step = 0.02, 1e-5
    ours = {}
    for name in ("gauss-seidel", "jacobi"):
        scenario = make_scenario(1, "proposed", stop_time=stop, step=step, master=name, output_interval=step)
        assert run_scenario(scenario, tmp_path / name, fmus=fmu_dir)["status"] == "completed"
        ours[name] = read_csv(str(tmp_path / name / RESULTS_CSV))
    ssp = write_ssp(make_scenario(1, "proposed", stop_time=stop, step=step), fmu_dir, tmp_path / "case1.ssp")
    subprocess.run([OMSIMULATOR, f"--stopTime={stop}", f"--stepSize={step}", "--resultFile=oms.csv", ssp.name],
                   cwd=tmp_path, check=True, timeout=600)
    reference = ours["gauss-seidel"]
    for signal in ("plant.y[1]", "plant.y[2]"):
        time, theirs = _column(tmp_path / "oms.csv", signal)
        assert time[-1] == pytest.approx(stop)
        coupling = np.max(np.abs(ours["jacobi"][signal] - reference[signal]))
        deviation = np.max(np.abs(np.interp(reference["time"], time, theirs) - reference[signal]))
        assert deviation <= 2 * coupling + 1e-9, (signal, deviation, coupling)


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
