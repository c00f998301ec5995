"""The FMI 3.0 FMUs in a C host without Python (orchestration/interop/fmi3_host.c), compared with fmpy
running the same calls and with the FMI 2.0 plant in the FMI 2.0 C host.

The host process gets no LD_PRELOAD and no Python environment variables: the FMU's FMI 3.0 loader
(fmus/loader/flexarm_loader3.c) must load libpython by itself.
"""
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from flexarm.orchestration.cosim.fmu_description import read_description
from flexarm.orchestration.interop.c_host import (
    HOST_STOPPED,
    compile_c_host,
    compile_c_host3,
    host_early_return,
    host_log,
    host_rows,
    host_stop,
    run_c_host,
)
from flexarm.orchestration.interop.check.harness import Fmpy3Instance, real_outputs

N_STEPS, RUNS = 5, 2
TORQUE = {"tau[1]": 0.3, "tau[2]": -0.1}


@pytest.fixture(scope="session")
def c_hosts(tmp_path_factory) -> dict:
    work_dir = tmp_path_factory.mktemp("c_hosts")
    hosts = {"fmi2": compile_c_host(work_dir), "fmi3": compile_c_host3(work_dir)}
    if None in hosts.values():
        pytest.skip("no C compiler to build the test hosts")
    return hosts


def _unzipped(fmu: Path, folder: Path) -> Path:
    zipfile.ZipFile(fmu).extractall(folder)
    return folder


def _host_run(host, fmu, tmp_path, inputs, rejected=(), n_steps=N_STEPS, early_return=False):
    """The host's run of `fmu` (its default step), inputs and rejected by element name; the
    description used, the process and its rows."""
    md = read_description("plant", fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [v.valueReference for v in real_outputs(md)]
    step = float(md.defaultExperiment.stepSize)
    result = run_c_host(host, _unzipped(fmu, tmp_path / f"{Path(fmu).stem}_{md.fmiVersion}"), md, 0.0, step,
                        n_steps, RUNS, [(vr[name], value) for name, value in inputs.items()], outputs,
                        [(vr[name], value) for name, value in rejected], timeout=120, early_return=early_return)
    return md, result, host_rows(result)


def _fmpy_rows(fmu, tmp_path, inputs):
    """The same calls as the host's first run, made by fmpy (`Fmpy3Instance`): [time, outputs...]."""
    with Fmpy3Instance(fmu, tmp_path, "fmpy") as instance:
        vrs = [instance.vr(name) for name in inputs]
        outputs = [v.valueReference for v in real_outputs(instance.view)]
        step = float(instance.model_description.defaultExperiment.stepSize)
        instance.initialize(0.0)
        rows = [[0.0, *instance.get_real(outputs)]]
        for k in range(N_STEPS):
            instance.set_real(vrs, list(inputs.values()))
            instance.do_step(k * step, step)
            rows.append([(k + 1) * step, *instance.get_real(outputs)])
    return np.array(rows)


def test_fmi3_plant_in_c_host_matches_fmpy_and_the_fmi2_plant(c_hosts, fmu_dir, fmu3_dir, tmp_path):
    """A short run of the FMI 3.0 plant under a constant torque, in a process without Python: the
    rows fmpy gets from the same calls, the second run after fmi3Reset repeats the first, values
    that break the input rules are refused with fmi3Error, and the FMI 2.0 plant in the FMI 2.0
    host gives the same outputs."""
    rejected = [("tau[2]", math.nan), ("tau[1]", math.inf)]
    md, result, rows = _host_run(c_hosts["fmi3"], fmu3_dir["FlexibleArm"], tmp_path, TORQUE, rejected)
    assert result.returncode == 0, result.stderr
    assert rows.shape == (RUNS * (N_STEPS + 1), 2 + len(real_outputs(md)))
    first, second = rows[rows[:, 0] == 0, 1:], rows[rows[:, 0] == 1, 1:]
    np.testing.assert_array_equal(first, second)
    assert np.ptp(first[:, 1:], axis=0).max() > 0.0, "the outputs never change"
    np.testing.assert_allclose(first, _fmpy_rows(fmu3_dir["FlexibleArm"], tmp_path, TORQUE), rtol=1e-12, atol=0.0)
    assert "tau[2] = nan rejected" in result.stderr and "tau[1] = inf rejected" in result.stderr

    md2, result2, rows2 = _host_run(c_hosts["fmi2"], fmu_dir["FlexibleArm"], tmp_path, TORQUE)
    assert result2.returncode == 0, result2.stderr
    assert [v.name for v in real_outputs(md2)] == [v.name for v in real_outputs(md)]
    np.testing.assert_allclose(rows, rows2, rtol=1e-12, atol=1e-15)


def test_fmi3_controller_in_c_host_matches_fmpy(c_hosts, fmu3_dir, tmp_path):
    """The proposed controller's torque and weights from the C host equal fmpy's, errors nudged off zero."""
    inputs = {"y[1]": 0.01, "y[2]": -0.02, "y_d[1]": 0.2, "y_d[2]": 0.1, "y_d_dot[1]": 0.05}
    md, result, rows = _host_run(c_hosts["fmi3"], fmu3_dir["NNTipController"], tmp_path, inputs)
    assert result.returncode == 0, result.stderr
    first = rows[rows[:, 0] == 0, 1:]
    assert np.all(first[1:, 1:3] != 0.0), "no torque"
    np.testing.assert_allclose(first, _fmpy_rows(fmu3_dir["NNTipController"], tmp_path, inputs), rtol=1e-12,
                               atol=0.0)


def test_fmi3_plant_discard_stops_the_c_host_with_its_reason(c_hosts, fmu3_dir, tmp_path):
    """A torque far beyond the paper's drives the deflection out of range: the plant discards a step
    (fmi3Discard) and says why; the host stops there after the rows of the steps before."""
    _, result, rows = _host_run(c_hosts["fmi3"], fmu3_dir["FlexibleArm"], tmp_path,
                                {"tau[1]": 5e3, "tau[2]": -5e3}, n_steps=2000)
    assert result.returncode == HOST_STOPPED, result.stderr
    time, status = host_stop(result)
    assert status == 2 and 0.0 < time < 2.0
    assert rows[-1, 1] == pytest.approx(time)
    assert any(level == 2 and "exceeds divergence_ratio" in text for level, text in host_log(result)), result.stderr


def test_fmi3_plant_early_return_stops_the_c_host_at_the_divergence_time(c_hosts, fmu3_dir, tmp_path):
    """The same torque with earlyReturnAllowed: the plant returns early inside the step it discards
    without it, at the time it reaches the limit, and asks to end the run; the host's last row is at
    that time, with the deflection ratio at the limit."""
    torque = {"tau[1]": 5e3, "tau[2]": -5e3}
    _, discarded, _ = _host_run(c_hosts["fmi3"], fmu3_dir["FlexibleArm"], tmp_path / "discard", torque, n_steps=2000)
    md, result, rows = _host_run(c_hosts["fmi3"], fmu3_dir["FlexibleArm"], tmp_path / "early", torque, n_steps=2000,
                                 early_return=True)
    assert result.returncode == HOST_STOPPED, result.stderr
    assert host_early_return(discarded) is None
    time, last, terminate = host_early_return(result)
    step = float(md.defaultExperiment.stepSize)
    assert time == host_stop(discarded)[0] and time < last < time + step and terminate
    assert rows[-1, 1] == last and rows[-2, 1] == pytest.approx(time)
    ratios = [2 + i for i, v in enumerate(real_outputs(md)) if v.name.startswith("deflection_ratio[")]
    assert max(rows[-1, ratios]) == pytest.approx(1.0, rel=1e-6)        # divergence_ratio's default
    assert max(rows[-2, ratios]) < 1.0
