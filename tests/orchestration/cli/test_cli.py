"""The flexarm command line, run as a subprocess on directories of stand-in FMUs."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from fmpy.util import read_csv

from flexarm.orchestration.packaging.stand_ins import stand_in_dir

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def fakes(loop_fmus):
    return loop_fmus


@pytest.fixture(scope="session")
def fmus(fakes, tmp_path_factory) -> Path:
    return stand_in_dir(fakes, tmp_path_factory.mktemp("cli_fmus"))


def _command(fmus: Path, out: Path, *extra: str):
    return [sys.executable, "-m", "flexarm.orchestration.cli", "run", "--case", "1", "--controller", "proposed",
            "--stop-time", "1", "--step", "1e-3", "--fmus", str(fmus), "--quiet", "--out", str(out), *extra]


def flexarm(fmus: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run(_command(fmus, out, *extra), cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)


def assert_one_line_error(result, *fragments):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flexarm: error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


def test_completed_run(fmus, tmp_path):
    result = flexarm(fmus, tmp_path, "--record", "controller.z", "--master", "jacobi")
    assert result.returncode == 0, result.stderr
    assert "completed at t=1 s" in result.stdout
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["status"] == "completed" and metrics["master"] == "jacobi" and metrics["macro_steps"] == 1000
    table = read_csv(tmp_path / "results.csv")
    assert table["time"][-1] == 1.0 and {"controller.z[1]", "controller.z[2]"} <= set(table.dtype.names)


def test_corrupt_fmu_file(fmus, tmp_path):
    broken = tmp_path / "fmus"
    broken.mkdir()
    for fmu in fmus.glob("*.fmu"):
        (broken / fmu.name).write_bytes(fmu.read_bytes())
    (broken / "FlexibleArm.fmu").write_bytes(b"PK\x03\x04 truncated")
    result = flexarm(broken, tmp_path / "out")
    assert_one_line_error(result, "FlexibleArm.fmu", "not an FMU")
    assert not (tmp_path / "out").exists()


def test_fmu_with_a_broken_binary(fmus, tmp_path):
    broken = tmp_path / "fmus"
    broken.mkdir()
    for fmu in fmus.glob("*.fmu"):
        with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(broken / fmu.name, "w") as target:
            for item in source.infolist():
                data = source.read(item)
                if fmu.stem == "FlexibleArm" and item.filename.startswith("binaries/"):
                    data = b"not a shared library"
                target.writestr(item, data)
    assert_one_line_error(flexarm(broken, tmp_path / "out"), "cannot load", "plant")


def test_wrong_names_and_values(fmus, tmp_path):
    assert_one_line_error(flexarm(fmus, tmp_path, "--set", "plant.mass=1"), "has no variable 'mass'")
    assert_one_line_error(flexarm(fmus, tmp_path, "--set", "plant.m_p=heavy"), "plant.m_p", "not a finite Real")
    assert_one_line_error(flexarm(fmus, tmp_path, "--set", "plant.m_p"), "NAME=VALUE")
    assert_one_line_error(flexarm(fmus, tmp_path, "--record", "plant.tip_z"), "has no variable 'tip_z'")
    assert_one_line_error(flexarm(fmus, tmp_path, "--step", "3e-3"), "whole number of steps")
    assert_one_line_error(flexarm(fmus, tmp_path, "--engine", "monolithic", "--step-control"),
                          "co-simulation engine only")
    assert not (tmp_path / "results.csv").exists()


def test_fmu_failing_mid_run(fmus, tmp_path):
    result = flexarm(fmus, tmp_path, "--set", "plant.fail_time=0.25")
    assert result.returncode == 1
    assert "failed at t=0.25 s" in result.stdout
    assert "plant returned fmi2Error from fmi2DoStep at t=0.25 s" in result.stdout
    assert "simulated actuator fault" in result.stdout            # the FMU's own log line
    table = read_csv(tmp_path / "results.csv")
    assert table["time"][-1] == 0.25 and len(table) == 251
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["status"] == "failed" and metrics["t_end"] == 0.25 and "actuator fault" in metrics["message"]


def test_divergence_is_a_result(fmus, tmp_path):
    result = flexarm(fmus, tmp_path, "--set", "plant.diverge_time=0.5")
    assert result.returncode == 0 and "diverged at t=0.5 s" in result.stdout
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "diverged"
    assert read_csv(tmp_path / "results.csv")["time"][-1] == 0.5


def test_ssp_package_runs_like_its_case(fmus, tmp_path, capsys):
    """flexarm export-ssp, then flexarm run --ssp with the package's settings: the same results.csv,
    byte for byte, and the same metrics as flexarm run of the case; options given win."""
    from flexarm.orchestration import cli
    ssp, case = tmp_path / "case2.ssp", ["--case", "2", "--controller", "proposed", "--alpha", "0.8"]
    settings = ["--stop-time", "0.05", "--step", "1e-3"]
    assert cli.main(["export-ssp", *case, *settings, "--fmus", str(fmus), "--out", str(ssp)]) == 0
    assert cli.main(["run", "--ssp", str(ssp), "--quiet", "--out", str(tmp_path / "package")]) == 0
    assert cli.main(["run", *case, *settings, "--fmus", str(fmus), "--quiet", "--out", str(tmp_path / "case")]) == 0
    assert (tmp_path / "package" / "results.csv").read_bytes() == (tmp_path / "case" / "results.csv").read_bytes()
    from_package, direct = (json.loads((tmp_path / run / "metrics.json").read_text()) for run in ("package", "case"))
    assert from_package.pop("ssp") == "case2.ssp" and from_package.pop("wall_time_s") > 0
    del direct["wall_time_s"]
    assert from_package == direct and direct["stop_time"] == 0.05 and direct["case"] == 2

    out = tmp_path / "changed"
    assert cli.main(["run", "--ssp", str(ssp), "--stop-time", "0.02", "--master", "jacobi",
                     "--set", "plant.damping=0.3", "--quiet", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert (metrics["stop_time"], metrics["master"], metrics["parameters"]["plant.damping"]) == (0.02, "jacobi", "0.3")
    assert read_csv(out / "results.csv")["time"][-1] == 0.02
    capsys.readouterr()

    for argv, fragment in ((["run", "--out", str(tmp_path / "x")], "or --ssp"),
                           (["run", "--ssp", str(ssp), "--case", "1", "--out", str(tmp_path / "x")], "--case cannot")):
        assert cli.main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("flexarm: error: ") and fragment in lines[0]
    assert not (tmp_path / "x").exists()


def test_ctrl_c_keeps_what_was_computed(fmus, tmp_path):
    env = dict(os.environ)
    command = _command(fmus, tmp_path, "--stop-time", "1000")
    process = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".results.csv.*")) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130, stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    table = read_csv(tmp_path / "results.csv")
    assert metrics["status"] == "interrupted" and 0 < metrics["t_end"] < 1000
    assert table["time"][-1] == metrics["t_end"]
    assert not list(tmp_path.glob(".results.csv.*"))


def test_help_lists_every_command_without_importing_their_modules():
    from flexarm.orchestration.cli.dispatch import COMMAND_MODULES
    probe = ("import sys\nfrom flexarm.orchestration.cli import dispatch\ndispatch._parser(None).format_help()\n"
             "print(' '.join(m for m in sys.modules if m.startswith('flexarm.orchestration.')))")
    loaded = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True,
                            check=True).stdout.split()
    commands = {f"flexarm.orchestration.cli.{module}" for module, _ in COMMAND_MODULES.values()}
    assert not (commands | {"flexarm.orchestration.studies.sweep", "flexarm.orchestration.studies.reproduce"}) & set(loaded)
    usage = subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", "--help"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout
    for command in COMMAND_MODULES:
        assert command in usage, command
    bench = subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", "bench", "--help"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout
    assert "--quick" in bench and "--json" in bench
