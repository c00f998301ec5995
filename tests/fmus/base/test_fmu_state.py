"""FMU state: fmi2GetFMUstate / SetFMUstate / FreeFMUstate and (de)serialization restore everything.

Through fmpy on every project FMU: run to t1, save the state, run to t2, restore, run to t2 again:
the outputs repeat bit for bit; the serialized state, loaded into a fresh instance, continues the
same way. Directly in Python on the demo slave: what a snapshot holds, and that foreign or corrupt
states are refused without changing the instance.
"""
import json
import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy_host import FmpyInstance, status_of
from test_slave_base import DemoSlave, _initialized

from flexarm.fmus.base import STEPPING, FmuInputError

FMI_ERROR = 3
STEPS_BEFORE, STEPS_AFTER = 4, 4


def _inputs_at(description, t):
    """Legal, time-varying Real inputs: start value plus a small signal, kept inside [min, max]."""
    values = {}
    for k, v in enumerate(u for u in description.modelVariables if u.causality == "input" and u.type == "Real"):
        value = float(v.start) + 0.1 * (k + 1) * math.sin(3.0 * t + k)
        low = -math.inf if v.min is None else float(v.min)
        high = math.inf if v.max is None else float(v.max)
        values[v.valueReference] = min(max(value, low), high)
    return values


def _run(fmu, description, t0, step, n_steps):
    """n_steps communication steps from t0 with the inputs of `_inputs_at`; rows of all Real outputs."""
    outputs = [v.valueReference for v in description.modelVariables
               if v.causality == "output" and v.type == "Real"]
    rows = []
    for k in range(n_steps):
        t = t0 + k * step
        inputs = _inputs_at(description, t)
        if inputs:
            fmu.slave.setReal(list(inputs), list(inputs.values()))
        fmu.slave.doStep(t, step)
        rows.append(fmu.slave.getReal(outputs))
    return np.array(rows)


@pytest.mark.parametrize("model", ["FlexibleArm", "NNTipController", "LewisNNController", "TipTrajectory"])
def test_restored_state_repeats_the_run_bit_for_bit(fmu_dir, tmp_path, model):
    fmu_path = fmu_dir[model]
    description = read_model_description(str(fmu_path))
    assert description.coSimulation.canGetAndSetFMUstate and description.coSimulation.canSerializeFMUstate
    step = float(description.defaultExperiment.stepSize)
    t1 = STEPS_BEFORE * step

    fmu = FmpyInstance(fmu_path, tmp_path, "original")
    fmu.initialize()
    _run(fmu, description, 0.0, step, STEPS_BEFORE)
    state = fmu.slave.getFMUstate()
    serialized = fmu.slave.serializeFMUstate(state)
    first = _run(fmu, description, t1, step, STEPS_AFTER)
    fmu.slave.setFMUstate(state)
    again = _run(fmu, description, t1, step, STEPS_AFTER)
    fmu.slave.freeFMUstate(state)
    fmu.close()
    np.testing.assert_array_equal(again, first)
    assert np.ptp(first, axis=0).max() > 0.0, "the outputs must change, or the test proves nothing"

    fresh = FmpyInstance(fmu_path, tmp_path, "fresh")
    restored = fresh.slave.deSerializeFMUstate(serialized)
    fresh.slave.setFMUstate(restored)
    fresh.slave.freeFMUstate(restored)
    continued = _run(fresh, description, t1, step, STEPS_AFTER)
    fresh.close()
    np.testing.assert_array_equal(continued, first)


def test_foreign_state_is_an_fmi2_error_and_changes_nothing(fmu_dir, tmp_path):
    trajectory = FmpyInstance(fmu_dir["TipTrajectory"], tmp_path, "trajectory")
    trajectory.initialize()
    foreign = trajectory.slave.serializeFMUstate(trajectory.slave.getFMUstate())
    trajectory.close()

    arm = FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm")
    arm.initialize()
    arm.slave.setReal([arm.vr("tau[1]")], [0.5])
    state = arm.slave.deSerializeFMUstate(foreign)
    assert status_of(arm.slave.setFMUstate, state) == FMI_ERROR
    assert any(status == FMI_ERROR and "not a flexarm-fmu-state/1 state of FlexibleArm" in text
               for status, _, text in arm.messages)
    arm.slave.doStep(0.0, 1e-3)
    assert arm.slave.getReal([arm.vr("theta_dot[1]")])[0] > 0.0
    arm.close()


# ---------------------------------------------------------------- directly in Python
def test_snapshot_holds_variables_time_state_and_warnings():
    demo = _initialized(DemoSlave(instance_name="demo"))
    demo.set_boolean([demo.value_reference("hold")], [True])
    demo.do_step(0.0, 0.1)
    demo.set_real([demo.value_reference("u[1]")], [1.0 / 3.0])
    snapshot = json.loads(demo._get_fmu_state())
    assert snapshot["model"] == "DemoSlave" and snapshot["state"] == STEPPING and snapshot["time"] == 0.1
    assert snapshot["warned"] == ["hold"]
    assert snapshot["variables"]["u"]["__ndarray__"][0] == 1.0 / 3.0     # exact: repr of the float
    assert snapshot["variables"]["steps"] == 1 and snapshot["variables"]["m"]["shape"] == [2, 2]


def test_snapshot_is_not_changed_by_later_steps_and_restores_types():
    demo = _initialized(DemoSlave(instance_name="demo"))
    demo.set_real([demo.value_reference("u[1]")], [2.0])
    state = demo._get_fmu_state()
    x_saved = demo.x.copy()
    demo.do_step(0.0, 0.1)
    demo.set_boolean([demo.value_reference("hold")], [True])
    demo.do_step(0.1, 0.1)
    demo._set_fmu_state(state)
    np.testing.assert_array_equal(demo.x, x_saved)
    assert demo.time == 0.0 and demo.steps == 0 and type(demo.steps) is int and demo.hold is False
    assert demo.x.dtype == float and demo.m.shape == (2, 2)
    # the warning given after the snapshot is given again
    demo.set_boolean([demo.value_reference("hold")], [True])
    demo.do_step(0.0, 0.1)
    assert sum("held constant" in m.msg for m in demo.log_queue) == 2


def test_state_of_an_uninitialized_instance_restores_the_instantiated_state():
    demo = DemoSlave(instance_name="demo")
    state = demo._get_fmu_state()
    _initialized(demo)
    demo._set_fmu_state(state)
    with pytest.raises(FmuInputError, match="fmi2DoStep is not allowed in state instantiated"):
        demo.do_step(0.0, 0.1)
    demo.set_real([demo.value_reference("tau")], [2.0])    # a fixed parameter is settable again


@pytest.mark.parametrize("corrupt, reason", [
    (b"not json", "is not a serialized DemoSlave state"),
    (json.dumps({"format": "other"}).encode(), "is not a flexarm-fmu-state/1 state of DemoSlave"),
])
def test_corrupt_states_are_refused(corrupt, reason):
    demo = _initialized(DemoSlave(instance_name="demo"))
    with pytest.raises(FmuInputError, match=reason):
        demo._set_fmu_state(corrupt)
    assert demo.state == STEPPING


def test_state_of_another_version_is_refused_before_anything_changes():
    demo = _initialized(DemoSlave(instance_name="demo"))
    snapshot = json.loads(demo._get_fmu_state())
    snapshot["time"] = 5.0
    snapshot["variables"]["x"]["shape"] = [3]
    snapshot["variables"]["x"]["__ndarray__"] = [1.0, 2.0, 3.0]
    with pytest.raises(FmuInputError, match=r"x has shape \(3,\), not \(2,\)"):
        demo._set_fmu_state(json.dumps(snapshot).encode())
    del snapshot["variables"]["x"]
    with pytest.raises(FmuInputError, match="saved by another version"):
        demo._set_fmu_state(json.dumps(snapshot).encode())
    assert demo.time == 0.0
