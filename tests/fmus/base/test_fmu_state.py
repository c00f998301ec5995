"""FMU state: fmi2GetFMUstate / SetFMUstate / FreeFMUstate and (de)serialization restore everything.

Through fmpy on every project FMU: run to t1, save the state, run to t2, restore, run to t2 again:
the outputs repeat bit for bit; the serialized state, loaded into a fresh instance, continues the
same way; a state of another model or a corrupt one is refused with fmi2Error. Directly in Python
on the demo slave: what a snapshot holds, that it restores every bit, and that foreign, outdated,
truncated or corrupt states are refused without changing the instance.
"""
import math
import struct

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy_host import FmpyInstance, status_of
from test_slave_base import DemoSlave, _initialized

from flexarm.fmus.base import STEPPING, FmuInputError
from flexarm.fmus.base.fmu_state import FORMAT_VERSION, MAGIC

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
    assert any(status == FMI_ERROR and "is a state of TipTrajectory, not of FlexibleArm" in text
               for status, _, text in arm.messages)
    arm.slave.doStep(0.0, 1e-3)
    assert arm.slave.getReal([arm.vr("theta_dot[1]")])[0] > 0.0
    arm.close()


@pytest.mark.parametrize("damage, reason", [
    (lambda data: data[:-9], "is truncated or too long"),
    (lambda data: data[:20], "is truncated or too long"),
    (lambda data: data[:-1] + bytes([data[-1] ^ 0x10]), "is corrupt: its checksum does not match"),
    (lambda data: b"{}", "is not a serialized flexarm FMU state of FlexibleArm"),
])
def test_corrupt_or_short_state_is_an_fmi2_error_and_changes_nothing(fmu_dir, tmp_path, damage, reason):
    arm = FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm")
    arm.initialize()
    tau, outputs = [arm.vr("tau[1]")], [arm.vr("theta[1]"), arm.vr("theta_dot[1]"), arm.vr("energy")]
    arm.slave.setReal(tau, [0.5])
    arm.slave.doStep(0.0, 1e-3)
    saved = arm.slave.serializeFMUstate(arm.slave.getFMUstate())
    arm.slave.doStep(1e-3, 1e-3)
    before = arm.slave.getReal(outputs)
    state = arm.slave.deSerializeFMUstate(damage(bytes(saved)))
    assert status_of(arm.slave.setFMUstate, state) == FMI_ERROR
    assert any(status == FMI_ERROR and reason in text for status, _, text in arm.messages)
    assert arm.slave.getReal(outputs) == before
    arm.slave.doStep(2e-3, 1e-3)          # still at t = 2 ms: the refused state did not take it back
    arm.close()


# ---------------------------------------------------------------- directly in Python
def _decoded(slave):
    return slave._layout().decode(slave._get_fmu_state())


def test_snapshot_holds_variables_time_state_and_warnings():
    demo = _initialized(DemoSlave(instance_name="demo"))
    demo.set_boolean([demo.value_reference("hold")], [True])
    demo.do_step(0.0, 0.1)
    demo.set_real([demo.value_reference("u[1]")], [1.0 / 3.0])
    data = demo._get_fmu_state()
    assert data[:8] == MAGIC and struct.unpack_from("<I", data, 8)[0] == FORMAT_VERSION
    snapshot = demo._layout().decode(data)
    assert snapshot.state == STEPPING and snapshot.time == 0.1 and snapshot.stop_time is None
    assert snapshot.warned == {"hold"}
    assert snapshot.reals[demo._storage.layout["u"][0]] == 1.0 / 3.0
    assert snapshot.others == {"n_sub": 2, "hold": True, "steps": 1}
    assert type(snapshot.others["n_sub"]) is int and type(snapshot.others["hold"]) is bool


def test_every_bit_of_the_real_values_comes_back():
    demo = _initialized(DemoSlave(instance_name="demo"))
    unusual = np.array([-0.0, 5e-324, 1.0 / 3.0, -math.pi, 1e308, 2.0 ** -1074, np.nextafter(1.0, 2.0)])
    demo._storage.values[:unusual.size] = unusual
    saved = demo._storage.values.copy()
    state = demo._get_fmu_state()
    demo._storage.values[:] = 7.0
    demo._set_fmu_state(state)
    assert demo._storage.values.tobytes() == saved.tobytes()


def test_snapshot_is_not_changed_by_later_steps_and_restores_types():
    demo = _initialized(DemoSlave(instance_name="demo"))
    demo.set_real([demo.value_reference("u[1]")], [2.0])
    state = demo._get_fmu_state()
    x_saved, x_view = demo.x.copy(), demo.x
    demo.do_step(0.0, 0.1)
    demo.set_boolean([demo.value_reference("hold")], [True])
    demo.do_step(0.1, 0.1)
    demo._set_fmu_state(state)
    np.testing.assert_array_equal(demo.x, x_saved)
    assert demo.x is x_view                          # restored in place: the loader's addresses stay valid
    assert demo.time == 0.0 and demo.steps == 0 and type(demo.steps) is int and demo.hold is False
    assert demo.x.dtype == float and demo.m.shape == (2, 2) and type(demo.tau) is float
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


def _with_version(data: bytes, version: int) -> bytes:
    return data[:8] + struct.pack("<I", version) + data[12:]


@pytest.mark.parametrize("corrupt, reason", [
    (lambda data: b"not a state", "is not a serialized flexarm FMU state of DemoSlave"),
    (lambda data: b'{"format": "flexarm-fmu-state/1", "model": "DemoSlave"}', "is not a serialized flexarm"),
    (lambda data: _with_version(data, 1), "has format version 1; this DemoSlave reads version 2"),
    (lambda data: data[:-1], "is truncated or too long"),
    (lambda data: data + b"\0", "is truncated or too long"),
    (lambda data: data[:40] + bytes([data[40] ^ 1]) + data[41:], "is corrupt: its checksum does not match"),
    (lambda data: data[:-3] + bytes([data[-3] ^ 0x80]) + data[-2:], "is corrupt: its checksum does not match"),
])
def test_corrupt_states_are_refused_before_anything_changes(corrupt, reason):
    demo = _initialized(DemoSlave(instance_name="demo"))
    demo.set_real([demo.value_reference("u[1]")], [2.0])
    data = demo._get_fmu_state()
    demo.do_step(0.0, 0.1)
    before = demo._storage.values.copy()
    with pytest.raises(FmuInputError, match=reason):
        demo._set_fmu_state(corrupt(data))
    assert demo.state == STEPPING and demo.time == 0.1 and demo.steps == 1
    np.testing.assert_array_equal(demo._storage.values, before)
    assert any(reason.split(";")[0] in m.msg for m in demo.log_queue)


class _OtherDemo(DemoSlave):
    """The demo under another name: another model."""


_DemoSlave = DemoSlave


def _newer_demo(**kwargs):
    """The demo with one more variable: another version of the same model (same name)."""
    class DemoSlave(_DemoSlave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.declare("extra", "output", unit="1", description="A variable the older version lacks")
    return DemoSlave(**kwargs)


def test_state_of_another_model_or_version_is_refused_before_anything_changes():
    demo = _initialized(DemoSlave(instance_name="demo"))
    other = _initialized(_OtherDemo(instance_name="other"))
    other.do_step(0.0, 0.1)
    with pytest.raises(FmuInputError, match="is a state of _OtherDemo, not of DemoSlave"):
        demo._set_fmu_state(other._get_fmu_state())
    newer = _initialized(_newer_demo(instance_name="newer"))
    newer.do_step(0.0, 0.1)
    with pytest.raises(FmuInputError, match="saved by another version of DemoSlave"):
        demo._set_fmu_state(newer._get_fmu_state())
    assert demo.time == 0.0 and demo.steps == 0
