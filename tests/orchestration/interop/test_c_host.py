"""The FMUs in a C host without Python (orchestration/interop/fmi_host.c), compared with fmpy running the same calls.

The host process gets no LD_PRELOAD and no Python environment variables: the FMU's loader must find
Python by itself.
"""
import math
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy_host import run_sequence

from flexarm.orchestration.interop.c_host import compile_c_host, host_rows, python_free_environment, run_c_host
from flexarm.orchestration.interop.check.harness import nudged_start, real_inputs, real_outputs

N_STEPS, RUNS = 5, 2


@pytest.fixture(scope="session")
def c_host(tmp_path_factory) -> Path:
    executable = compile_c_host(tmp_path_factory.mktemp("c_host"))
    if executable is None:
        pytest.skip("no C compiler to build the test host")
    return executable


def _run_host(c_host, unzip_dir, description, start, step, inputs, outputs, rejected=()):
    result = run_c_host(c_host, unzip_dir, description, start, step, N_STEPS, RUNS, inputs, outputs, rejected,
                        timeout=120)
    assert result.returncode == 0, result.stderr
    return host_rows(result).tolist(), result.stderr


def _compare_with_fmpy(c_host, fmu: Path, tmp_path, inputs, outputs, rejected=()):
    unzip_dir = tmp_path / "c_host_unzip"
    zipfile.ZipFile(fmu).extractall(unzip_dir)
    description = read_model_description(str(fmu))
    experiment = description.defaultExperiment
    start, step = float(experiment.startTime or 0.0), float(experiment.stepSize)
    rows, messages = _run_host(c_host, unzip_dir, description, start, step, inputs, outputs, rejected)
    fmpy_rows = run_sequence(fmu, tmp_path, start, step, N_STEPS, RUNS, inputs, outputs)
    assert len(rows) == RUNS * (N_STEPS + 1)
    np.testing.assert_allclose(np.array(rows), np.array(fmpy_rows), rtol=1e-12, atol=0.0)
    # fmi2Reset restores the start: the second run repeats the first
    np.testing.assert_array_equal(np.array(rows[:N_STEPS + 1])[:, 1:], np.array(rows[N_STEPS + 1:])[:, 1:])
    return rows, messages


def test_demo_fmu_in_c_host(c_host, demo_fmu, tmp_path):
    description = read_model_description(str(demo_fmu))
    vr = {v.name: v.valueReference for v in description.modelVariables}
    inputs = [(vr["u[1]"], 1.5), (vr["u[2]"], -0.5)]
    outputs = [vr[name] for name in ("x[1]", "x[2]", "y_ff[1]", "corner")]
    rejected = [(vr["tau"], 1.0), (vr["gain"], 11.0), (vr["u[1]"], math.nan)]
    rows, messages = _compare_with_fmpy(c_host, demo_fmu, tmp_path, inputs, outputs, rejected)
    assert rows[1][2] == pytest.approx(1.5 * (1.0 - math.exp(-0.01 / 0.5)))
    assert "gain = 11.0 rejected" in messages and "fixed parameter" in messages


def _served(messages: str):
    """(fmi2GetReal, fmi2SetReal, fmi2DoStep) calls the loader answered without Python, from the host's report."""
    found = re.search(r"served by the loader: fmi2GetReal (\d+), fmi2SetReal (\d+), fmi2DoStep (\d+)", messages)
    assert found, messages
    return tuple(int(count) for count in found.groups())


def test_project_fmus_in_c_host(c_host, fmu_dir, tmp_path):
    """Every project FMU, inputs slightly off their start values, all Real outputs, against fmpy; the
    loader answers the calls of every step of the plant and of the controllers (their torque
    included) without Python, also in a host without Python."""
    for model, fmu in fmu_dir.items():
        description = read_model_description(str(fmu))
        inputs = [(v.valueReference, nudged_start(v, k)) for k, v in enumerate(real_inputs(description))]
        outputs = [v.valueReference for v in real_outputs(description)]
        rows, messages = _compare_with_fmpy(c_host, fmu, tmp_path / model, inputs, outputs)
        assert np.ptp(np.array(rows)[:, 2:], axis=0).max() > 0.0, f"{model}: outputs never change"
        if model in ("FlexibleArm", "NNTipController", "LewisNNController"):
            assert _served(messages) == (RUNS * (N_STEPS + 1), RUNS * N_STEPS, RUNS * N_STEPS)


def test_libpython_override_is_honoured(c_host, demo_fmu, tmp_path):
    """FLEXARM_LIBPYTHON takes precedence over the path recorded at build time."""
    unzip_dir = tmp_path / "unzip"
    zipfile.ZipFile(demo_fmu).extractall(unzip_dir)
    environment = dict(python_free_environment(), FLEXARM_LIBPYTHON=str(tmp_path / "no_libpython.so"))
    result = run_c_host(c_host, unzip_dir, read_model_description(str(demo_fmu)), 0.0, 0.01, 1, 1, (), (),
                        environment=environment, timeout=60)
    assert result.returncode == 1
    assert "cannot load libpython" in result.stderr and "no_libpython.so" in result.stderr
