"""The FMI 3.0 wrapper of the slaves (fmus/base/fmi3_slave.py), in Python and as built FMI 3.0 FMUs."""
import shutil
import xml.etree.ElementTree as ET
import zipfile

import fmpy
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave, fmi3Discard, fmi3Error
from fmpy.validation import validate_fmu

from flexarm.fmus.base import FmuInputError
from flexarm.fmus.base.fmi3_slave import Fmi3Slave
from flexarm.fmus.plant.slave import FlexibleArm


class FlexibleArm3(Fmi3Slave, FlexibleArm):
    """The plant with the FMI 3.0 entry points, outside an FMU."""


def vrs_by_name(slave):
    return {variable.name: variable.vr for variable in slave._fmi3_variables().values()}


def test_arrays_are_read_and_set_whole_with_the_checks_of_their_elements():
    slave = FlexibleArm3(instance_name="plant")
    vr = vrs_by_name(slave)
    slave.set_float64([vr["tau"]], [1.5, -2.0])
    assert slave.get_float64([vr["tau"], 0]) == [1.5, -2.0, 0.0]    # 0: time
    with pytest.raises(FmuInputError, match=r"tau\[2\] = nan rejected"):
        slave.set_float64([vr["tau"]], [3.0, float("nan")])
    assert slave.get_float64([vr["tau"]]) == [1.5, -2.0]            # a refused call changes nothing
    with pytest.raises(FmuInputError, match="1 values given for the 2 elements"):
        slave.set_float64([vr["tau"]], [3.0])
    with pytest.raises(FmuInputError, match="time is the independent variable"):
        slave.set_float64([0], [1.0])
    with pytest.raises(FmuInputError, match=r"\(N\) is a Int32, not a Float64"):
        slave.get_float64([vr["N"]])
    assert slave.get_int32([vr["N"]]) == [2, 2]


def test_a_bad_step_names_the_fmi3_function():
    slave = FlexibleArm3(instance_name="plant")
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    with pytest.raises(FmuInputError, match="fmi3DoStep: communication point 1.0 differs"):
        slave.do_step(1.0, 1e-3)


@pytest.fixture
def instance(fmu3_dir, tmp_path):
    """An instantiated FMI 3.0 plant (through its loader) and its log."""
    path = fmu3_dir["FlexibleArm"]
    md = fmpy.read_model_description(path)
    unzipped = fmpy.extract(path, str(tmp_path / "plant"))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="FlexibleArm", instanceName="plant")
    log = []
    fmu.instantiate(logMessage=lambda env, status, category, message: log.append((status, message.decode())))
    yield fmu, {v.name: v.valueReference for v in md.modelVariables}, log
    fmu.freeInstance()
    shutil.rmtree(unzipped, ignore_errors=True)


def test_fmi3_fmus_pass_fmpy_validate_and_declare_arrays(fmu3_dir):
    for model, path in fmu3_dir.items():
        assert validate_fmu(str(path)) == [], model
    with zipfile.ZipFile(fmu3_dir["FlexibleArm"]) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
        names = archive.namelist()
    assert root.get("fmiVersion") == "3.0"
    cosim = root.find("CoSimulation")
    assert cosim.get("canGetAndSetFMUState") == cosim.get("canSerializeFMUState") == "true"
    assert cosim.get("hasEventMode") == "false"
    variables = {v.get("name"): v for v in root.find("ModelVariables")}
    assert variables["time"].get("causality") == "independent"
    assert variables["tau"].tag == "Float64" and variables["tau"].get("unit") == "N.m"
    assert [d.get("start") for d in variables["tau"].findall("Dimension")] == ["2"]
    assert [d.get("start") for d in variables["delta"].findall("Dimension")] == ["2", "4"]
    assert variables["theta"].get("displayUnit") == "deg"
    assert variables["N"].tag == "Int32" and variables["N"].get("start") == "2 2"
    outputs = {o.get("valueReference"): o.get("dependencies") for o in root.find("ModelStructure").iter("Output")}
    assert outputs[variables["theta"].get("valueReference")] == ""      # the plant has no direct feedthrough
    assert "binaries/x86_64-linux/FlexibleArm.so" in names and "binaries/x86_64-linux/pythonfmu3-export.so" in names


def test_start_time_reaches_the_slave_through_the_loader(instance):
    fmu, vr, _ = instance
    fmu.enterInitializationMode(startTime=1.5)
    fmu.exitInitializationMode()
    assert fmu.getFloat64([0]) == [1.5]
    fmu.setFloat64([vr["tau"]], [0.1, 0.0])
    assert fmu.doStep(1.5, 1e-3)[3] == pytest.approx(1.501)             # lastSuccessfulTime


def test_bad_input_is_fmi3_error_naming_variable_and_value_and_changes_nothing(instance):
    fmu, vr, log = instance
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.setFloat64([vr["tau"]], [0.5, 0.25])
    with pytest.raises(FMICallException) as error:
        fmu.setFloat64([vr["tau"]], [float("inf"), 1.0])
    assert error.value.status == fmi3Error
    assert log[-1] == (fmi3Error, "tau[1] = inf rejected: inf is not finite")
    assert fmu.getFloat64([vr["tau"]], 2) == [0.5, 0.25]
    with pytest.raises(FMICallException) as error:
        fmu.doStep(0.5, 1e-3)
    assert error.value.status == fmi3Error and "fmi3DoStep: communication point 0.5" in log[-1][1]


def test_divergence_is_fmi3_discard_and_the_state_round_trips(instance):
    fmu, vr, log = instance
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    state = fmu.getFMUState()
    serialized = fmu.serializeFMUState(state)
    fmu.setFloat64([vr["tau"]], [0.3, -0.1])
    fmu.doStep(1e-3, 1e-3)
    after = fmu.getFloat64([vr["theta"], vr["delta"]], 10)
    restored = fmu.deserializeFMUState(serialized)
    fmu.setFMUState(restored)
    fmu.setFloat64([vr["tau"]], [0.3, -0.1])
    fmu.doStep(1e-3, 1e-3)
    assert fmu.getFloat64([vr["theta"], vr["delta"]], 10) == after
    fmu.freeFMUState(state)
    fmu.freeFMUState(restored)
    fmu.setFloat64([vr["tau"]], [1e6, 1e6])                             # drives the arm far beyond its model
    with pytest.raises(FMICallException) as error:
        for k in range(2, 2000):
            fmu.doStep(k * 1e-3, 1e-3)
    assert error.value.status == fmi3Discard
    assert any(status == fmi3Discard or "diverged" in text for status, text in log)
