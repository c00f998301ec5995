"""The FMI 3.0 plant's early return from fmi3DoStep at the time the arm diverges (fmus/plant/divergence_time.py)."""
import shutil

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard
from fmpy.fmi3 import FMU3Slave, fmi3Discard, fmi3Warning
from scipy.integrate import solve_ivp

from flexarm.fmus.base.fmi3_early_return import EarlyReturn
from flexarm.fmus.base.fmi3_slave import Fmi3Slave
from flexarm.fmus.plant.arm_model import ArmModel, ArmParameters
from flexarm.fmus.plant.divergence_time import LOCATION_ACCURACY, last_valid_duration
from flexarm.fmus.plant.native_step import PlantStep
from flexarm.fmus.plant.slave import FlexibleArm

H = 1e-3
#: A limit the arm reaches within a few tens of milliseconds under TORQUE (the paper's 1.0 takes a
#: closed loop that drives it there); tight integrator tolerances, so that the FMU and a direct
#: simulation agree to about the location accuracy.
SETTINGS = {"divergence_ratio": 0.01, "rtol": 1e-10, "atol": 1e-13}
TORQUE = [2.0, -0.5]
STATE = ("theta", "theta_dot", "delta", "delta_dot")


def test_bisection_returns_the_last_valid_duration_within_the_accuracy():
    crossing = 3.3e-4
    found = last_valid_duration(lambda s: s < crossing, H)
    assert found < crossing <= found + LOCATION_ACCURACY


def _open(path, tmp_path, fmi3, early_return_allowed=False):
    md = fmpy.read_model_description(path)
    unzipped = fmpy.extract(path, str(tmp_path / ("fmi3" if fmi3 else "fmi2")))
    log = []
    if fmi3:
        fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="FlexibleArm", instanceName="plant")
        fmu.instantiate(earlyReturnAllowed=early_return_allowed,
                        logMessage=lambda env, status, category, message: log.append((status, message.decode())))
    else:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="FlexibleArm", instanceName="plant")
        fmu.instantiate(callbacks=None)
    vr = {v.name: v.valueReference for v in md.modelVariables if "[" not in v.name}
    if not fmi3:   # FMI 2.0 scalars: the first element's reference, the others follow
        vr = {v.name.split("[")[0]: v.valueReference for v in reversed(md.modelVariables)}
    set_real = fmu.setFloat64 if fmi3 else fmu.setReal
    for name, value in SETTINGS.items():
        set_real([vr[name]], [value])
    if fmi3:
        fmu.enterInitializationMode()
    else:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    tau = [vr["tau"]] if fmi3 else [vr["tau"], vr["tau"] + 1]
    set_real(tau, TORQUE)
    return fmu, vr, log, unzipped


def _state(fmu, vr):
    """theta, theta_dot, delta, delta_dot of the FMI 3.0 plant (2, 2, 8, 8 values)."""
    return {name: np.array(fmu.getFloat64([vr[name]], 2 if name.startswith("theta") else 8)) for name in STATE}


@pytest.fixture
def fmi3_plant(fmu3_dir, tmp_path):
    opened = []

    def open_plant(early_return_allowed):
        plant = _open(fmu3_dir["FlexibleArm"], tmp_path / str(len(opened)), True, early_return_allowed)
        opened.append(plant)
        return plant[:3]
    yield open_plant
    for fmu, _, _, unzipped in opened:
        fmu.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)


def _step_until_it_stops(fmu, vr):
    """Steps of H until one does not end at t + H: (t of that step, the state at t, doStep's outputs)."""
    t = 0.0
    for _ in range(1000):
        before = _state(fmu, vr)
        event, terminate, early, last = fmu.doStep(t, H)
        if early:
            return t, before, (event, terminate, early, last)
        t = last
    raise AssertionError("the plant did not stop")


def test_early_return_stops_at_the_divergence_with_the_state_there(fmi3_plant, fmu_dir, tmp_path):
    fmu, vr, log = fmi3_plant(True)
    t, before, (event, terminate, early, t_stop) = _step_until_it_stops(fmu, vr)
    assert early and terminate and not event
    assert t < t_stop < t + H
    assert fmu.getFloat64([0]) == [t_stop]                        # the FMU's time is lastSuccessfulTime
    ratio = fmu.getFloat64([vr["deflection_ratio"]], 2)[0]
    assert SETTINGS["divergence_ratio"] * (1 - 1e-5) < ratio <= SETTINGS["divergence_ratio"]
    assert log[-1][0] == fmi3Warning and f"diverged at t = {t_stop:.9g} s" in log[-1][1]

    # the FMI 2.0 plant with the same inputs discards the step from the same t
    fmu2, vr2, _, unzipped = _open(fmu_dir["FlexibleArm"], tmp_path / "fmi2", False)
    try:
        k = 0
        with pytest.raises(FMICallException) as discarded:
            while True:
                fmu2.doStep(k * H if k else 0.0, H)
                k += 1
        assert discarded.value.status == fmi2Discard
    finally:
        fmu2.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)
    assert k * H == pytest.approx(t, abs=1e-12) and k * H < t_stop <= (k + 1) * H

    # a direct simulation of the plant's equations from the state at t reaches the limit at t_stop
    model = ArmModel(ArmParameters())
    x0 = model.initial_state(before["theta"], before["theta_dot"], before["delta"].reshape(2, 4),
                             before["delta_dot"].reshape(2, 4))
    length = ArmParameters().l[0]

    def reaches_limit(_, x):
        return abs(model.tip_deflections(x)[0][0]) / length - SETTINGS["divergence_ratio"]
    reaches_limit.terminal = True
    solution = solve_ivp(lambda _, x: model.derivative(x, TORQUE), (t, t + H), x0, method="Radau",
                         rtol=1e-12, atol=1e-14, events=reaches_limit)
    assert abs(solution.t_events[0][0] - t_stop) < 10 * LOCATION_ACCURACY


def test_without_early_return_the_step_is_discarded_as_before(fmi3_plant):
    fmu, vr, log = fmi3_plant(False)
    t = 0.0
    with pytest.raises(FMICallException) as discarded:
        for _ in range(1000):
            before = _state(fmu, vr)
            t = fmu.doStep(t, H)[3]
    assert discarded.value.status == fmi3Discard
    assert fmu.getFloat64([0]) == [t]                               # the state kept at the step's start
    assert all(np.array_equal(value, before[name]) for name, value in _state(fmu, vr).items())
    assert "state kept at t" in log[-1][1]


def test_a_step_from_the_early_return_time_is_discarded(fmi3_plant):
    """The arm is at its limit at t*: a host that steps on anyway gets no progress, which is a discard
    (the state kept at t*), not another early return at the same time."""
    fmu, vr, log = fmi3_plant(True)
    _, _, (_, _, _, t_stop) = _step_until_it_stops(fmu, vr)
    at_limit = _state(fmu, vr)
    with pytest.raises(FMICallException) as discarded:
        fmu.doStep(t_stop, H)
    assert discarded.value.status == fmi3Discard
    assert fmu.getFloat64([0]) == [t_stop]
    assert all(np.array_equal(value, at_limit[name]) for name, value in _state(fmu, vr).items())
    assert f"state kept at t = {t_stop:.9g} s" in log[-1][1]


class _Plant3(Fmi3Slave, FlexibleArm):
    """The FMI 3.0 plant outside an FMU, stepping in C or in Python (`native`), early return allowed."""

    def early_return_allowed(self) -> bool:
        return True


def _early_return_time(native: bool) -> float:
    """The time the plant outside an FMU returns early at under TORQUE, stepping in C or in Python;
    checks that the step it is then asked for is discarded with the integrator's control kept."""
    plant = _Plant3(instance_name="plant")
    for name, value in SETTINGS.items():
        setattr(plant, name, value)
    plant.enter_initialization_mode()
    plant.exit_initialization_mode()
    plant.tau[:] = TORQUE
    assert (plant.native is not None) == native
    t = 0.0
    for _ in range(1000):
        returned = plant.do_step(t, H)
        if isinstance(returned, EarlyReturn):
            break
        assert returned is True
        t += H
    assert isinstance(returned, EarlyReturn) and t < returned.time < t + H
    control = plant.control.copy()
    assert plant.do_step(returned.time, H) is False                   # at the limit: discarded
    assert np.array_equal(plant.control, control)
    return returned.time


def test_the_python_step_returns_early_where_the_c_step_does(monkeypatch):
    in_c = _early_return_time(native=True)
    monkeypatch.setattr(PlantStep, "create", classmethod(lambda cls, slave, model: None))
    in_python = _early_return_time(native=False)
    assert abs(in_python - in_c) < 10 * LOCATION_ACCURACY
