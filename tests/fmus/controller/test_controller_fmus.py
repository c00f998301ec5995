"""The NN controller FMUs (NNTipController, LewisNNController) run with fmpy."""

import math
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from fmpy_host import FmpyInstance, status_of

from flexarm.fmus.controller import native_library
from flexarm.fmus.controller.integrator import integrate_weights
from flexarm.fmus.controller.laws import LewisLaw, ProposedLaw
from flexarm.orchestration.packaging.build import package_name

INPUT_NAMES = ("y", "y_dot", "y_d", "y_d_dot", "y_d_ddot")
STEP = 5e-3
N_STEPS = 100


def recorded_inputs(error_scale):
    """Input samples at the communication points: the paper's trajectory and an arm that lags it."""
    t = STEP * np.arange(N_STEPS + 1)
    y_d = np.array([np.sin(t), np.cos(t)])
    y_d_dot = np.array([np.cos(t), -np.sin(t)])
    y_d_ddot = -y_d
    lag = error_scale * np.array([0.1 + np.cos(3 * t), np.sin(2 * t)])
    lag_dot = error_scale * np.array([-3 * np.sin(3 * t), 2 * np.cos(2 * t)])
    return t, dict(y=y_d - lag, y_dot=y_d_dot - lag_dot, y_d=y_d, y_d_dot=y_d_dot, y_d_ddot=y_d_ddot)


def step_wise_signal(t, samples):
    """fmpy input table holding sample k over [t_k, t_k+1): each sample is repeated at the next time
    point, and fmpy takes the value after such a time event, so no interpolation happens."""
    names = [f"{base}[{i + 1}]" for base in INPUT_NAMES for i in range(2)]
    columns = np.array([samples[base][i] for base in INPUT_NAMES for i in range(2)])
    rows_t = np.concatenate(([t[0]], np.repeat(t[1:], 2)))
    rows_k = np.concatenate(([0], np.column_stack((np.arange(len(t) - 1), np.arange(1, len(t)))).ravel()))
    signal = np.zeros(len(rows_t), dtype=[("time", float)] + [(n, float) for n in names])
    signal["time"] = rows_t
    for j, name in enumerate(names):
        signal[name] = columns[j, rows_k]
    return signal


def held_input_reference(law, t, samples, max_substep):
    """What fmpy records: tau(z_0, u_0) at t_0, then tau(z_k+1, u_k) at t_k+1, where z_k+1 is z_k
    integrated over the step with u_k held, and u_k is still set when the outputs are read."""
    def controller_inputs(k):
        u = {name: samples[name][:, k] for name in INPUT_NAMES}
        return (u["y_d"] - u["y"], u["y_d_dot"] - u["y_dot"], u["y_d"], u["y_d_dot"], u["y_d_ddot"])

    z = law.initial_state()
    tau, norms = [law.torque(z, *controller_inputs(0))], [law.weight_norms(z)]
    for k in range(len(t) - 1):
        inputs = controller_inputs(k)
        z = integrate_weights(law, z, t[k + 1] - t[k], inputs, max_substep)
        tau.append(law.torque(z, *inputs))
        norms.append(law.weight_norms(z))
    return np.array(tau), np.array(norms)


CASES = {
    "NNTipController": (dict(Kp=(150.0, 170.0), E=80.0, Q=100.0, h=4, seed=3, init_scale=0.2, max_substep=5e-4),
                        ProposedLaw, 0.3),
    "LewisNNController": (dict(Kv=(10.0, 12.0), Lambda=(8.0, 10.0), F=1000.0, G=800.0, kappa=1.0, Kz=0.1,
                               Zm=1000.0, h=3, seed=5, init_scale=0.1, max_substep=2e-3), LewisLaw, 0.03),
}


def start_values_of(params):
    values = {}
    for name, value in params.items():
        if isinstance(value, tuple):
            values.update({f"{name}[{i + 1}]": v for i, v in enumerate(value)})
        else:
            values[name] = value
    return values


@pytest.mark.parametrize("model", sorted(CASES))
def test_fmu_torques_equal_the_plain_module_on_held_inputs(fmu_dir, model):
    params, law_class, error_scale = CASES[model]
    t, samples = recorded_inputs(error_scale)
    result = simulate_fmu(str(fmu_dir[model]), start_time=0.0, stop_time=t[-1], output_interval=STEP,
                          input=step_wise_signal(t, samples), start_values=start_values_of(params),
                          output=["tau[1]", "tau[2]", "e[1]", "e[2]", "W_norm", "V_norm"])
    np.testing.assert_allclose(result["time"], t, rtol=0, atol=1e-12)
    law_params = {k: v for k, v in params.items() if k != "max_substep"}
    tau_ref, norms_ref = held_input_reference(law_class(**law_params), t, samples, params["max_substep"])
    tau = np.column_stack((result["tau[1]"], result["tau[2]"]))
    # the same arithmetic in the FMU (its C library) and here (the Python twins): equal to round-off
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(tau_ref)))
    np.testing.assert_allclose(np.column_stack((result["W_norm"], result["V_norm"])), norms_ref, rtol=1e-12)
    # e is read with the inputs of the previous step still set, like tau
    e_ref = (samples["y_d"] - samples["y"])[:, np.r_[0, 0:N_STEPS]]
    np.testing.assert_allclose(np.array([result["e[1]"], result["e[2]"]]), e_ref, rtol=0, atol=1e-15)
    assert norms_ref[-1, 0] > 2.0 * norms_ref[0, 0]       # the weights did learn


def test_torque_has_direct_feedthrough(fmu_dir, tmp_path):
    instance = FmpyInstance(fmu_dir["NNTipController"], tmp_path)
    vr = instance.vr
    instance.initialize()
    tau_vrs = [vr("tau[1]"), vr("tau[2]")]
    # zero weights: tau = Kp sgn(e), with sgn(0) = 0
    assert instance.slave.getReal(tau_vrs) == [0.0, 0.0]
    instance.slave.setReal([vr("y_d[1]"), vr("y[2]")], [0.1, 0.2])
    assert instance.slave.getReal(tau_vrs) == [160.0, -160.0]
    assert instance.slave.getReal([vr("e[1]"), vr("e[2]")]) == [0.1, -0.2]
    instance.close()


@pytest.mark.parametrize("model", sorted(CASES))
def test_model_description_declares_the_feedthrough(fmu_dir, model):
    md = read_model_description(str(fmu_dir[model]))
    variables = {v.name: v for v in md.modelVariables}
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    assert inputs == {f"{n}[{i}]" for n in INPUT_NAMES for i in (1, 2)}
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert deps["tau[1]"] == deps["tau[2]"] == inputs
    assert deps["e[2]"] == {"y[2]", "y[1]", "y_d[1]", "y_d[2]"}
    assert deps["W_norm"] == deps["V_norm"] == set()
    assert variables["h"].type == "Integer" and variables["h"].variability == "fixed"
    assert md.defaultExperiment.stopTime == "20.0" and md.defaultExperiment.stepSize == "0.001"


@pytest.mark.parametrize("model, defaults", [
    ("NNTipController", {"Kp[1]": 160.0, "Kp[2]": 160.0, "E": 90.0, "Q": 90.0, "h": 5, "phi": 0.0}),
    ("LewisNNController", {"Kv[1]": 10.0, "Lambda[2]": 10.0, "F": 1000.0, "G": 1000.0, "kappa": 1.0,
                           "Kz": 0.1, "Zm": 1000.0, "h": 5})])
def test_parameters_default_to_the_paper(fmu_dir, model, defaults):
    variables = {v.name: v for v in read_model_description(str(fmu_dir[model])).modelVariables}
    for name, value in defaults.items():
        assert float(variables[name].start) == value, name
    for name in ("tau_max", "init_scale"):
        assert float(variables[name].start) == 0.0


@pytest.mark.parametrize("model, setter, name, value", [
    ("NNTipController", "setReal", "y_dot[2]", math.nan),
    ("LewisNNController", "setReal", "y_d_ddot[1]", math.inf),
    ("NNTipController", "setReal", "Kp[2]", -1.0),
    ("NNTipController", "setReal", "E", -90.0),
    ("LewisNNController", "setReal", "Lambda[1]", -10.0),
    ("LewisNNController", "setReal", "kappa", -1.0),
    ("NNTipController", "setInteger", "h", 0),
    ("LewisNNController", "setInteger", "h", 0),
])
def test_bad_values_give_fmi2_error_naming_the_variable(fmu_dir, tmp_path, model, setter, name, value):
    instance = FmpyInstance(fmu_dir[model], tmp_path)
    instance.slave.setupExperiment(startTime=0.0)
    instance.slave.enterInitializationMode()
    assert status_of(getattr(instance.slave, setter), [instance.vr(name)], [value]) == 3   # fmi2Error
    errors = [message for status, _, message in instance.messages if status == 3]
    assert errors and name in errors[-1]
    # the rejected value changed nothing: the instance initializes and steps normally
    instance.slave.exitInitializationMode()
    instance.slave.doStep(0.0, 1e-3)
    instance.close()


def test_diverging_weights_discard_the_step(fmu_dir, tmp_path):
    instance = FmpyInstance(fmu_dir["NNTipController"], tmp_path)
    vr = instance.vr
    instance.slave.setupExperiment(startTime=0.0)
    instance.slave.enterInitializationMode()
    instance.slave.setReal([vr("E"), vr("Q"), vr("init_scale")], [1e300, 1e300, 1.0])
    instance.slave.exitInitializationMode()
    norms = instance.slave.getReal([vr("W_norm"), vr("V_norm")])
    instance.slave.setReal([vr("y_d[1]"), vr("y_d[2]")], [1.0, -1.0])
    assert status_of(instance.slave.doStep, 0.0, 1e-3) == 2                                   # fmi2Discard
    assert instance.slave.getReal([vr("W_norm"), vr("V_norm")]) == norms
    assert any("diverged" in message for _, _, message in instance.messages)
    instance.close()


@pytest.mark.parametrize("model", ["NNTipController", "LewisNNController", "TipTrajectory"])
def test_fmpy_validation_reports_no_problem(fmu_dir, model):
    assert validate_fmu(str(fmu_dir[model])) == []


@pytest.mark.skipif(native_library.library() is None, reason="no C compiler: the controllers run their Python twins")
def test_controller_fmus_run_their_own_compiled_library(fmu_dir, tmp_path):
    """Both controller FMUs (and no other) carry the controller library; the controller's slave uses it."""
    for model, fmu in fmu_dir.items():
        member = f"resources/{package_name(model)}/controller/native/{native_library.LIBRARY_NAME}"
        with zipfile.ZipFile(fmu) as archive:
            carried = member in archive.namelist()
            assert carried == model.endswith("Controller"), model
            assert not carried or archive.read(member).startswith(b"\x7fELF")
    instance = FmpyInstance(fmu_dir["LewisNNController"], tmp_path)
    instance.initialize()
    instance.slave.doStep(0.0, 1e-3)
    package = package_name("LewisNNController")
    library = sys.modules[f"{package}.controller.native_library"].library()
    assert library is not None and Path(library._name).as_posix().endswith(
        f"{package}/controller/native/{native_library.LIBRARY_NAME}")
    instance.close()
