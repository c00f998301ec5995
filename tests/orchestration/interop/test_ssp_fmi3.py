"""SSP packages of FMI 3.0 components (`flexarm export-ssp --fmi-version 3`): run by the orchestrator
with the results of the FMI 2.0 package, and checked by `flexarm check`."""
import argparse
import zipfile

import numpy as np
from fmpy import read_model_description
from fmpy.util import read_csv

from flexarm.orchestration.cli.export_ssp import add_subcommand
from flexarm.orchestration.engines.runner import RESULTS_CSV
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.interop.check import NA, OK, check_fmus
from flexarm.orchestration.interop.ssp import write_ssp
from flexarm.orchestration.interop.ssp_run import run_ssp

#: A gentler loop than the paper's gains, so that a short run stays smooth (as in test_ssp); the
#: package carries these start values, Kp[i] an element of the FMI 3.0 array Kp.
GENTLE = (("controller.Kp[1]", "2"), ("controller.Kp[2]", "2"), ("controller.E", "5"), ("controller.Q", "5"),
          ("controller.phi", "0.1"))


def _export(fmus_dir, out, version):
    parser = argparse.ArgumentParser()
    add_subcommand(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["export-ssp", "--case", "2", "--controller", "lewis", "--stop-time", "0.05",
                              "--fmus", str(fmus_dir), "--fmi-version", version, "--out", str(out)])
    assert args.handler(args) == 0
    return out


def test_exported_fmi3_package_holds_fmi3_fmus(fmu3_dir, tmp_path):
    ssp = _export(next(iter(fmu3_dir.values())).parent, tmp_path / "lewis3.ssp", "3")
    with zipfile.ZipFile(ssp) as archive:
        archive.extractall(tmp_path / "unzipped")
        fmus = [name for name in archive.namelist() if name.endswith(".fmu")]
    assert sorted(fmus) == [f"resources/{m}.fmu" for m in ("FlexibleArm", "LewisNNController", "TipTrajectory")]
    assert {read_model_description(str(tmp_path / "unzipped" / name)).fmiVersion for name in fmus} == {"3.0"}


def test_fmi3_package_runs_like_the_fmi2_package(fmu_dir, fmu3_dir, tmp_path):
    """The same case packed with FMI 2.0 and with FMI 3.0 FMUs: the orchestrator's CSV agrees to
    1e-12 in every column, and so do the run's status and end."""
    scenario = make_scenario(2, "proposed", 0.8, stop_time=0.05, overrides=GENTLE)
    runs = {}
    for version, fmus in (("2", fmu_dir), ("3", fmu3_dir)):
        ssp = write_ssp(scenario, fmus, tmp_path / f"case2_fmi{version}.ssp")
        metrics = run_ssp(ssp, tmp_path / f"run{version}")
        runs[version] = metrics, read_csv(tmp_path / f"run{version}" / RESULTS_CSV)
    (metrics2, rows2), (metrics3, rows3) = runs["2"], runs["3"]
    assert metrics3["status"] == metrics2["status"] == "completed"
    assert metrics3["t_end"] == metrics2["t_end"]
    assert rows3.dtype.names == rows2.dtype.names and len(rows3) == len(rows2) > 40
    for column in rows2.dtype.names:
        np.testing.assert_allclose(rows3[column], rows2[column], rtol=0, atol=1e-12, err_msg=column)
    assert np.ptp(rows3["plant.theta[1]"]) > 0.0


def test_fmi3_package_is_checked(fmu3_dir, tmp_path):
    """validate (the SSD and the orchestrator's plan) runs; fmpy's SSP simulation takes FMI 1.0 and 2.0
    components only, so the simulate check does not apply."""
    ssp = write_ssp(make_scenario(1, "lewis", stop_time=0.01), fmu3_dir, tmp_path / "case1_fmi3.ssp")
    row = check_fmus([ssp], stop_time=0.002)[ssp]
    assert row["validate"].status == OK, row
    assert row["simulate"].status == NA and "FMI 3.0" in row["simulate"].detail
