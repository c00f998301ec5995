"""`FmuUnit.bound_real_io`, the implicit master's direct fmi2SetReal / fmi2GetReal calls: the values
fmpy's calls set and read, the buffers read at each call, and an error status raised as fmpy does."""
from __future__ import annotations

import ctypes

import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from flexarm.orchestration.cosim.fmu_unit import FmuUnit


def references(*vrs: int):
    return (ctypes.c_uint * len(vrs))(*vrs)


def test_bound_real_io_sets_and_gets_as_fmpy_and_raises_on_an_error_status(loop_fmus):
    path = loop_fmus["FakeController"]
    description = read_model_description(str(path))
    inputs = [v for v in description.modelVariables if v.type == "Real" and v.causality == "input"][:2]
    assert len(inputs) == 2
    unit = FmuUnit("controller", path, description)
    try:
        unit.instantiate()
        unit.initialize(0.0, None)
        vrs = references(*(v.valueReference for v in inputs))
        values, read = (ctypes.c_double * 2)(0.25, -3.5), (ctypes.c_double * 2)()
        set_real, get_real = unit.bound_real_io(vrs, values, vrs, read)
        set_real()
        assert [unit.read_real(v) for v in inputs] == [0.25, -3.5]
        get_real()
        assert list(read) == [0.25, -3.5]
        values[0] = 1.0e-7                       # the buffers are read at each call
        set_real()
        get_real()
        assert list(read) == [1.0e-7, -3.5]

        unknown = references(max(v.valueReference for v in description.modelVariables) + 1000)
        bad_set, bad_get = unit.bound_real_io(unknown, values, unknown, read)
        for call, function in ((bad_set, "fmi2SetReal"), (bad_get, "fmi2GetReal")):
            with pytest.raises(FMICallException) as raised:
                call()
            assert raised.value.function == function and raised.value.status >= 3   # fmi2Error or worse
    finally:
        unit.close()
