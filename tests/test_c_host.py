"""The FMUs in a C host without Python (tests/c_host/fmi_host.c), compared with fmpy running the same calls.

The host process gets no LD_PRELOAD and no Python environment variables: the FMU's loader must find
Python by itself.
"""
import math
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from fmpy_host import run_sequence
from orchestration.build import LOADER_SOURCE

HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi_host.c"
N_STEPS, RUNS = 5, 2


@pytest.fixture(scope="session")
def c_host(tmp_path_factory) -> Path:
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler to build the test host")
    executable = tmp_path_factory.mktemp("c_host") / "fmi_host"
    subprocess.run([compiler, "-O1", "-I", str(LOADER_SOURCE.parent), "-o", str(executable), str(HOST_SOURCE),
                    "-ldl"], check=True)
    return executable


def _python_free_environment() -> dict:
    return {key: value for key, value in os.environ.items()
            if key not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "VIRTUAL_ENV")}


def _run_host(c_host, unzip_dir, model, start, step, inputs, outputs, rejected=()):
    arguments = [str(c_host), str(unzip_dir), model, repr(start), repr(step), str(N_STEPS), str(RUNS),
                 ",".join(f"{vr}={value!r}" for vr, value in inputs) or "-",
                 ",".join(str(vr) for vr in outputs)]
    if rejected:
        arguments.append(",".join(f"{vr}={value!r}" for vr, value in rejected))
    result = subprocess.run(arguments, capture_output=True, text=True, env=_python_free_environment(),
                            timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    return [[float(field) for field in line.split(",")] for line in lines[1:]], result.stderr


def _compare_with_fmpy(c_host, fmu: Path, tmp_path, inputs, outputs, rejected=()):
    unzip_dir = tmp_path / "c_host_unzip"
    zipfile.ZipFile(fmu).extractall(unzip_dir)
    description = read_model_description(str(fmu))
    model = description.coSimulation.modelIdentifier
    experiment = description.defaultExperiment
    start, step = float(experiment.startTime or 0.0), float(experiment.stepSize)
    host_rows, messages = _run_host(c_host, unzip_dir, model, start, step, inputs, outputs, rejected)
    fmpy_rows = run_sequence(fmu, tmp_path, start, step, N_STEPS, RUNS, inputs, outputs)
    assert len(host_rows) == RUNS * (N_STEPS + 1)
    np.testing.assert_allclose(np.array(host_rows), np.array(fmpy_rows), rtol=1e-12, atol=0.0)
    # fmi2Reset restores the start: the second run repeats the first
    np.testing.assert_array_equal(np.array(host_rows[:N_STEPS + 1])[:, 1:], np.array(host_rows[N_STEPS + 1:])[:, 1:])
    return host_rows, messages


def test_demo_fmu_in_c_host(c_host, demo_fmu, tmp_path):
    description = read_model_description(str(demo_fmu))
    vr = {v.name: v.valueReference for v in description.modelVariables}
    inputs = [(vr["u[1]"], 1.5), (vr["u[2]"], -0.5)]
    outputs = [vr[name] for name in ("x[1]", "x[2]", "y_ff[1]", "corner")]
    rejected = [(vr["tau"], 1.0), (vr["gain"], 11.0), (vr["u[1]"], math.nan)]
    rows, messages = _compare_with_fmpy(c_host, demo_fmu, tmp_path, inputs, outputs, rejected)
    assert rows[1][2] == pytest.approx(1.5 * (1.0 - math.exp(-0.01 / 0.5)))
    assert "gain = 11.0 rejected" in messages and "fixed parameter" in messages


def _nudged_start(variable, k: int) -> float:
    """The start value plus 0.1 (k + 1) for the k-th input, unless that leaves [min, max]: small, legal
    and different inputs, so that errors between them are not zero."""
    value = float(variable.start) + 0.1 * (k + 1)
    inside = (variable.min is None or value >= float(variable.min)) and \
        (variable.max is None or value <= float(variable.max))
    return value if inside else float(variable.start)


def test_project_fmus_in_c_host(c_host, fmu_dir, tmp_path):
    """Every project FMU, inputs slightly off their start values, all Real outputs, against fmpy."""
    for model, fmu in fmu_dir.items():
        description = read_model_description(str(fmu))
        real_inputs = [v for v in description.modelVariables if v.causality == "input" and v.type == "Real"]
        inputs = [(v.valueReference, _nudged_start(v, k)) for k, v in enumerate(real_inputs)]
        outputs = [v.valueReference for v in description.modelVariables
                   if v.causality == "output" and v.type == "Real"]
        rows, _ = _compare_with_fmpy(c_host, fmu, tmp_path / model, inputs, outputs)
        assert np.ptp(np.array(rows)[:, 2:], axis=0).max() > 0.0, f"{model}: outputs never change"


def test_libpython_override_is_honoured(c_host, demo_fmu, tmp_path):
    """FLEXARM_LIBPYTHON takes precedence over the path recorded at build time."""
    unzip_dir = tmp_path / "unzip"
    zipfile.ZipFile(demo_fmu).extractall(unzip_dir)
    environment = dict(_python_free_environment(), FLEXARM_LIBPYTHON=str(tmp_path / "no_libpython.so"))
    result = subprocess.run([str(c_host), str(unzip_dir), "DemoSlave", "0", "0.01", "1", "1", "-", "-"],
                            capture_output=True, text=True, env=environment, timeout=60)
    assert result.returncode == 1
    assert "cannot load libpython" in result.stderr and "no_libpython.so" in result.stderr
