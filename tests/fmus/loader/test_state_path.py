"""The loader's FMU states: fmi2GetFMUstate / fmi2SetFMUstate of a slave with a native step kept in C.

Through fmpy and direct ctypes calls on the project's FMUs: in Step Mode the loader answers the state
calls of the plant, both controllers and the trajectory itself (its counters say so); a state it keeps
serializes to the very bytes the Python path (FLEXARM_NO_FAST_PATH=1) gives, and restoring it repeats
the steps bit for bit as there, also when Python changed the instance after the state was taken (a
warning given); a state of one instance restores in another instance of the same model and is refused
by another model, as on the Python path; a state given to fmi2GetFMUstate is updated in place, and a
handle that is no state of the FMU, or a too small serialization buffer, is an fmi2Error.
"""
import ctypes

import numpy as np
import pytest
from fmpy_host import FmpyInstance, loader_counts, status_of

FMI_OK, FMI_WARNING, FMI_ERROR = 0, 1, 3
H = 1e-3
MODELS = ("FlexibleArm", "NNTipController", "LewisNNController", "TipTrajectory")


def _served_states(fmu: FmpyInstance):
    """(fmi2GetFMUstate, fmi2SetFMUstate) calls of the instance the loader answered itself."""
    return loader_counts(fmu, "flexarm_loader_served_states", 2)


def _reals(fmu: FmpyInstance, causality: str):
    return [v.valueReference for v in fmu.model_description.modelVariables
            if v.causality == causality and v.type == "Real"]


def _run(fmu: FmpyInstance, first: int, steps: int, torque: float = 0.3):
    """Rows of all Real outputs after each of `steps` steps from step `first` on, the inputs changing
    at every step (a plant's torque, a controller's measurements and references)."""
    inputs, outputs, rows = _reals(fmu, "input"), _reals(fmu, "output"), []
    for k in range(first, first + steps):
        if inputs:
            fmu.slave.setReal(inputs, [torque * (1 + 0.1 * k) * (-1) ** i + 0.01 * i for i in range(len(inputs))])
        fmu.slave.doStep(k * H, H)
        rows.append(fmu.slave.getReal(outputs))
    return np.array(rows)


def _outputs_now(fmu: FmpyInstance):
    return np.array([fmu.slave.getReal(_reals(fmu, "output"))])


def _both_paths(monkeypatch, sequence):
    """`sequence(name)` with the fast path, then without it (each in its own copy of the FMU, `name`)."""
    fast = sequence("fast")
    monkeypatch.setenv("FLEXARM_NO_FAST_PATH", "1")
    return fast, sequence("slow")


@pytest.mark.parametrize("model", MODELS)
def test_a_state_kept_in_c_serializes_and_restores_as_on_the_python_path(fmu_dir, tmp_path, monkeypatch, model):
    def sequence(name):
        with FmpyInstance(fmu_dir[model], tmp_path, name) as fmu:
            fmu.initialize()
            _run(fmu, 0, 5)
            fmu.slave.doStep(5 * H, H)     # the outputs computed when read are out of date in the state
            state = fmu.slave.getFMUstate()
            saved = bytes(fmu.slave.serializeFMUstate(state))
            ahead = np.vstack([_outputs_now(fmu), _run(fmu, 6, 3)])
            fmu.slave.setFMUstate(state)
            again = np.vstack([_outputs_now(fmu), _run(fmu, 6, 3)])
            later = fmu.slave.getFMUstate()
            saved_later = bytes(fmu.slave.serializeFMUstate(later))
            for handle in (state, later):
                fmu.slave.freeFMUstate(handle)
            return saved, saved_later, ahead, again, _served_states(fmu)

    (saved, saved_later, ahead, again, served), slow = _both_paths(monkeypatch, sequence)
    assert saved == slow[0] and saved_later == slow[1]
    np.testing.assert_array_equal(again, ahead)
    np.testing.assert_array_equal(ahead, slow[2])
    np.testing.assert_array_equal(again, slow[3])
    assert np.ptp(ahead, axis=0).max() > 0.0, "the outputs must change, or the test proves nothing"
    assert saved != saved_later
    assert served == (2, 1) and slow[4] == (0, 0)


def test_a_state_taken_before_python_warned_restores_the_warning_too(fmu_dir, tmp_path, monkeypatch):
    """The warning changes what Python holds (the warnings given): the state taken before it goes back
    through Python, and the warning comes again, as on the Python path."""
    def sequence(name):
        with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, name) as arm:
            arm.slave.setupExperiment(startTime=0.0)
            arm.slave.enterInitializationMode()
            arm.slave.setReal([arm.vr("deflection_ratio_limit")], [1e-6])
            arm.slave.exitInitializationMode()
            _run(arm, 0, 2, torque=0.0)
            state = arm.slave.getFMUstate()
            ahead = _run(arm, 2, 4)
            arm.slave.setFMUstate(state)
            again = _run(arm, 2, 4)
            arm.slave.freeFMUstate(state)
            warnings = [text for status, _, text in arm.messages if status == FMI_WARNING]
            return ahead, again, warnings, _served_states(arm)

    (ahead, again, warnings, served), slow = _both_paths(monkeypatch, sequence)
    np.testing.assert_array_equal(again, ahead)
    np.testing.assert_array_equal(ahead, slow[0])
    np.testing.assert_array_equal(again, slow[1])
    assert warnings == slow[2] and len(warnings) == 2 and "passed deflection_ratio_limit" in warnings[0]
    assert served == (1, 0)      # kept in C, restored by Python (the warnings given had changed)


def test_a_state_restores_in_another_instance_and_is_refused_by_another_model(fmu_dir, tmp_path):
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm, \
            FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "other") as other, \
            FmpyInstance(fmu_dir["NNTipController"], tmp_path, "controller") as controller:
        for fmu in (arm, other, controller):
            fmu.initialize()
        _run(arm, 0, 5)
        _run(other, 0, 2, torque=-1.0)
        state = arm.slave.getFMUstate()
        other.slave.setFMUstate(state)
        np.testing.assert_array_equal(_run(other, 5, 3), _run(arm, 5, 3))
        assert _served_states(arm) == (1, 0) and _served_states(other) == (0, 0)

        assert status_of(controller.slave.setFMUstate, state) == FMI_ERROR
        assert any(status == FMI_ERROR and "is a state of FlexibleArm, not of NNTipController" in text
                   for status, _, text in controller.messages)
        arm.slave.freeFMUstate(state)


def _state_functions(fmu: FmpyInstance):
    dll = fmu.slave.dll
    handle_p = ctypes.POINTER(ctypes.c_void_p)
    for name, argtypes in (("fmi2GetFMUstate", [ctypes.c_void_p, handle_p]),
                           ("fmi2SetFMUstate", [ctypes.c_void_p, ctypes.c_void_p]),
                           ("fmi2FreeFMUstate", [ctypes.c_void_p, handle_p]),
                           ("fmi2SerializeFMUstate", [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p,
                                                      ctypes.c_size_t])):
        getattr(dll, name).restype, getattr(dll, name).argtypes = ctypes.c_int, argtypes
    return dll


def test_a_state_given_to_get_is_updated_in_place_and_a_foreign_handle_is_an_error(fmu_dir, tmp_path):
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm:
        dll, component = _state_functions(arm), arm.slave.component
        arm.slave.setupExperiment(startTime=0.0)
        arm.slave.enterInitializationMode()
        state = ctypes.c_void_p()
        assert dll.fmi2GetFMUstate(component, ctypes.byref(state)) == FMI_OK     # Python's (not in Step Mode)
        first = state.value
        arm.slave.exitInitializationMode()
        _run(arm, 0, 3)
        assert dll.fmi2GetFMUstate(component, ctypes.byref(state)) == FMI_OK     # the same state, now in C
        assert state.value == first and _served_states(arm) == (1, 0)
        rows = _run(arm, 3, 2)
        assert dll.fmi2SetFMUstate(component, state) == FMI_OK
        np.testing.assert_array_equal(_run(arm, 3, 2), rows)

        size = len(arm.slave.serializeFMUstate(state))
        buffer = ctypes.create_string_buffer(size)
        assert dll.fmi2SerializeFMUstate(component, state, buffer, size - 1) == FMI_ERROR
        not_a_state = ctypes.create_string_buffer(64)
        assert dll.fmi2SetFMUstate(component, ctypes.cast(not_a_state, ctypes.c_void_p)) == FMI_ERROR
        assert dll.fmi2FreeFMUstate(component, ctypes.byref(state)) == FMI_OK and state.value is None
        assert dll.fmi2FreeFMUstate(component, ctypes.byref(state)) == FMI_OK     # NULL: nothing to free
        errors = [text for status, _, text in arm.messages if status == FMI_ERROR]
        assert any(f"size = {size - 1} bytes given for a state of {size} bytes" in text for text in errors)
        assert any("fmi2SetFMUstate: the FMU state" in text and "is not one of this FMU's" in text
                   for text in errors)
