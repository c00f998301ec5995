"""FlexibleArm.fmu through FMI: validation, standalone simulation against the plain model, bad input."""
import math

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from fmpy_host import FmpyInstance, status_of
from scipy.integrate import solve_ivp

from flexarm.fmus.plant.arm_model import ArmModel, ArmParameters

FMI_ERROR = 3


@pytest.fixture(scope="module")
def arm_fmu(fmu_dir):
    return fmu_dir["FlexibleArm"]


def test_model_description_is_valid_and_complete(arm_fmu):
    assert validate_fmu(str(arm_fmu)) == []
    md = read_model_description(str(arm_fmu))
    names = {v.name: v for v in md.modelVariables}
    for name in ("tau[1]", "theta[2]", "delta[2,2]", "delta_dot[1,1]", "d[1]", "y[2]", "y_dot[1]",
                 "tip_x", "tip_y", "deflection_ratio[1]", "f[1,2]", "EI[2]", "l[1]", "alpha", "N[1]"):
        assert name in names, name
    assert all(v.description for v in md.modelVariables)
    assert all(v.unit for v in md.modelVariables if v.type == "Real")
    assert float(md.defaultExperiment.stopTime) == 20.0
    # outputs depend on the state only: no direct feedthrough from tau
    assert all(not out.dependencies for out in md.outputs)


def test_calculated_frequencies_are_the_clamped_mass_modes(arm_fmu):
    result = simulate_fmu(str(arm_fmu), stop_time=0.01, output_interval=0.01,
                          start_values={"m_p": 0.1, "J_p": 0.0005}, output=["f[1,1]", "f[1,2]", "f[2,1]", "f[2,2]"])
    f = [result[name][0] for name in ("f[1,1]", "f[1,2]", "f[2,1]", "f[2,2]")]
    np.testing.assert_allclose(np.round(f, 2), [0.48, 1.80, 2.18, 15.91])


def _plain_response(params, tau_of_t, stop, step):
    """The plain model under a torque held over each step of length ``step`` (as the FMU sees it)."""
    model = ArmModel(params)
    x = model.initial_state()
    ys = [model.outputs(x).y]
    for k in range(int(round(stop / step))):
        tau = np.asarray(tau_of_t(k * step), float)
        x = solve_ivp(lambda t, s: model.derivative(s, tau), (0, step), x, method="Radau",
                      rtol=1e-9, atol=1e-11).y[:, -1]
        ys.append(model.outputs(x).y)
    return np.array(ys)


@pytest.mark.slow
@pytest.mark.parametrize("signal", ["constant", "sinusoid"])
def test_standalone_simulation_matches_plain_model(arm_fmu, signal):
    stop, step = 1.0, 0.01
    tau_of_t = {"constant": lambda t: (0.4, -0.1),
                "sinusoid": lambda t: (0.5 * math.sin(2 * math.pi * t), 0.2 * math.cos(3 * t))}[signal]
    t = np.arange(0, stop + step / 2, step)
    inputs = np.array([(ti, *tau_of_t(ti)) for ti in t], dtype=[("time", float), ("tau[1]", float), ("tau[2]", float)])
    result = simulate_fmu(str(arm_fmu), stop_time=stop, step_size=step, output_interval=step, input=inputs,
                          start_values={"damping": 0.2}, output=["y[1]", "y[2]"],
                          apply_default_start_values=False)
    # fmpy interpolates inputs linearly between the sample times it is given; each sample is held
    # here by giving the held value at both ends of its step
    expected = _plain_response(ArmParameters(damping=0.2), tau_of_t, stop, step)
    got = np.column_stack([result["y[1]"], result["y[2]"]])
    np.testing.assert_allclose(got[:len(expected)], expected[:len(got)], atol=2e-3 if signal == "sinusoid" else 1e-6)


def _set(fmu, name, value):
    setter = fmu.slave.setInteger if isinstance(value, int) else fmu.slave.setReal
    return status_of(setter, [fmu.vr(name)], [value])


def _initialize(fmu):
    fmu.slave.setupExperiment(startTime=0.0)
    fmu.slave.enterInitializationMode()
    return status_of(fmu.slave.exitInitializationMode)


@pytest.mark.parametrize("name, value", [("tau[1]", float("nan")), ("tau[2]", float("inf")), ("alpha", 1.5),
                                         ("N[1]", 5), ("l[2]", -0.5), ("EI[1]", 0.0), ("rho[2]", 0.0)])
def test_bad_input_gives_fmi2_error_naming_the_variable(arm_fmu, tmp_path, name, value):
    fmu = FmpyInstance(arm_fmu, tmp_path)
    status = _set(fmu, name, value)
    if status == 0:  # accepted at set time (in range of the declared bounds), checked at initialization
        status = _initialize(fmu)
    assert status == FMI_ERROR
    assert any(name in message and str(value) in message for _, _, message in fmu.messages), fmu.messages
    fmu.slave.freeInstance()


def test_bad_step_sizes_give_fmi2_error_and_the_instance_goes_on(arm_fmu, tmp_path):
    fmu = FmpyInstance(arm_fmu, tmp_path)
    fmu.initialize()
    for h in (0.0, -1e-3, float("nan")):
        assert status_of(fmu.slave.doStep, 0.0, h) == FMI_ERROR
    assert status_of(fmu.slave.doStep, 0.5, 1e-3) == FMI_ERROR   # not the current time
    assert status_of(fmu.slave.doStep, 0.0, 1e-3) == 0
    fmu.close()


def test_two_instances_and_reset_behave(arm_fmu, tmp_path):
    first, second = FmpyInstance(arm_fmu, tmp_path, "first"), FmpyInstance(arm_fmu, tmp_path, "second")
    for fmu in (first, second):
        fmu.initialize()
    first.slave.setReal([first.vr("tau[1]")], [1.0])
    for k in range(10):
        first.slave.doStep(k * 1e-2, 1e-2)
        second.slave.doStep(k * 1e-2, 1e-2)
    assert first.slave.getReal([first.vr("theta[1]")])[0] > 0
    assert second.slave.getReal([second.vr("theta[1]")])[0] == 0.0
    first.slave.reset()
    first.initialize()
    assert first.slave.getReal([first.vr("theta[1]")])[0] == 0.0
    first.close()
    second.close()


def test_a_second_extraction_after_the_first_was_removed_loads_its_own_modules(arm_fmu):
    """fmpy removes what simulate_fmu extracted; a later run in the same interpreter that needs a module
    the first did not import (the terms for other numbers of modes) must still find it."""
    for n in ((2, 2), (1, 3), (4, 1)):
        result = simulate_fmu(str(arm_fmu), stop_time=0.01, output_interval=0.01,
                              start_values={"N[1]": n[0], "N[2]": n[1], "tau[1]": 0.1}, output=["theta[1]"])
        assert result["theta[1]"][-1] > 0
