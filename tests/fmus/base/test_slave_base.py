"""FlexarmSlave: declarations, validation, state machine, modelDescription, and behaviour inside an FMU."""
import importlib.util
import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu
from fmpy_host import FmpyInstance, status_of
from pythonfmu.enums import Fmi2Status

from flexarm.fmus.base import FlexarmSlave, FmuInputError
from flexarm.fmus.base.units import base_unit_exponents

FMI_ERROR, FMI_DISCARD = 3, 2


def _load_demo_module():
    # The demo module imports ".base" relatively, as it does inside the FMU's package copy.
    path = Path(__file__).resolve().parents[2] / "demo_slave.py"
    spec = importlib.util.spec_from_file_location("flexarm.fmus.demo_slave", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


DemoSlave = _load_demo_module().DemoSlave


@pytest.fixture
def demo():
    return DemoSlave(instance_name="demo")


def _initialized(slave):
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    return slave


def _logged(slave, status):
    return [m.msg for m in slave.log_queue if m.status == status]


# ---------------------------------------------------------------- declarations
def test_declare_creates_attributes_and_structured_scalars(demo):
    assert isinstance(demo.tau, float) and isinstance(demo.n_sub, int) and demo.hold is False
    assert demo.u.shape == (2,) and demo.m.shape == (2, 2) and demo.x.dtype == float
    names = [spec.name for spec in demo.scalar_variables]
    assert names[:3] == ["u[1]", "u[2]", "tau"]
    assert "m[2,1]" in names and "corner" in names
    assert demo.scalar_variables[demo.value_reference("m[1,2]")].description == "Demo matrix entry (1,2)"
    assert demo.scalar_variables[demo.value_reference("u[2]")].description == "Input torque of channel 2"


@pytest.mark.parametrize("unit, exponents", [
    ("N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    ("rad/s2", {"s": -2, "rad": 1}),
    ("kg.m2", {"kg": 1, "m": 2}),
    ("N.m2", {"kg": 1, "m": 3, "s": -2}),
    ("kg/m", {"kg": 1, "m": -1}),
    ("Hz", {"s": -1}),
    ("1/s", {"s": -1}),
    ("1", {}),
])
def test_base_unit_exponents(unit, exponents):
    assert base_unit_exponents(unit) == exponents


@pytest.mark.parametrize("unit", ["furlong", "m/", "N..m", "/s"])
def test_unknown_units_are_refused(unit):
    with pytest.raises(ValueError):
        base_unit_exponents(unit)


class _Bare(FlexarmSlave):
    def advance(self, t, h):
        return True


@pytest.mark.parametrize("kwargs", [
    dict(name="a", causality="input", start=0.0, description="no unit"),
    dict(name="a", causality="input", unit="m", start=0.0),
    dict(name="a", causality="output", unit="m", start=0.0, description="start on an output"),
    dict(name="a", causality="parameter", unit="m", description="parameter without start"),
    dict(name="a", causality="parameter", unit="m", start=5.0, max=1.0, description="start above max"),
    dict(name="a", causality="input", unit="m", start=0.0, variability="fixed", description="fixed input"),
    dict(name="a", causality="input", kind=int, unit="m", start=0, description="unit on an Integer"),
    dict(name="a", causality="input", unit="m", start=0.0, depends_on=("b",), description="not an output"),
    dict(name="a", causality="state", unit="m", description="bad causality"),
    dict(name="a", causality="input", shape=(2,), unit="m", start=0.0, description="entry ({i},{j})"),
])
def test_declaration_mistakes_are_refused(kwargs):
    with pytest.raises(ValueError):
        _Bare(instance_name="bare").declare(**kwargs)


def test_duplicate_names_and_dependencies_on_non_inputs_are_refused():
    slave = _Bare(instance_name="bare")
    slave.declare("a", "parameter", unit="m", start=1.0, description="a")
    with pytest.raises(ValueError):
        slave.declare("a", "input", unit="m", start=1.0, description="again")
    slave.declare("y", "output", unit="m", depends_on=("a",), description="y")
    with pytest.raises(ValueError, match="not inputs"):
        slave.to_xml()


# ---------------------------------------------------------------- validation of set values
@pytest.mark.parametrize("name, value, reason", [
    ("u[1]", math.nan, "not finite"),
    ("u[2]", math.inf, "not finite"),
    ("u[1]", 100.5, "outside"),
    ("tau", 0.0, "outside"),
])
def test_invalid_real_values_are_rejected_and_logged(demo, name, value, reason):
    vr = demo.value_reference(name)
    with pytest.raises(FmuInputError, match=reason):
        demo.set_real([vr], [value])
    assert any(name in msg and reason in msg for msg in _logged(demo, Fmi2Status.error))


def test_integer_values_must_be_integral_and_in_range(demo):
    vr = demo.value_reference("n_sub")
    with pytest.raises(FmuInputError, match="integer"):
        demo.set_integer([vr], [2.5])
    with pytest.raises(FmuInputError, match="outside"):
        demo.set_integer([vr], [5])
    demo.set_integer([vr], [3])
    assert demo.n_sub == 3 and demo.get_integer([vr]) == [3]


def test_rejected_call_changes_nothing(demo):
    vrs = [demo.value_reference("u[1]"), demo.value_reference("u[2]")]
    with pytest.raises(FmuInputError):
        demo.set_real(vrs, [1.0, math.nan])
    assert demo.get_real(vrs) == [0.0, 0.0]


def test_wrong_type_and_unknown_references_are_rejected(demo):
    with pytest.raises(FmuInputError, match="Integer"):
        demo.get_real([demo.value_reference("n_sub")])
    with pytest.raises(FmuInputError, match="does not exist"):
        demo.get_real([10_000])


def test_outputs_are_not_settable(demo):
    with pytest.raises(FmuInputError, match="cannot be set"):
        demo.set_real([demo.value_reference("x[1]")], [1.0])


def test_fixed_parameters_freeze_at_initialization_tunable_ones_do_not(demo):
    _initialized(demo)
    with pytest.raises(FmuInputError, match="fixed parameter"):
        demo.set_real([demo.value_reference("tau")], [1.0])
    demo.set_real([demo.value_reference("gain")], [2.0])
    assert demo.gain == 2.0


# ---------------------------------------------------------------- state machine and stepping
def test_do_step_requires_initialization(demo):
    with pytest.raises(FmuInputError, match="not allowed in state instantiated"):
        demo.do_step(0.0, 0.1)


def test_exit_initialization_mode_runs_on_initialize(demo):
    demo.set_real([demo.value_reference("tau")], [0.25])
    _initialized(demo)
    assert demo.get_real([demo.value_reference("corner")])[0] == pytest.approx(1 / (2 * math.pi * 0.25))
    assert any("100 % of tau" in msg for msg in _logged(demo, Fmi2Status.ok))


def test_initial_unknowns_are_computed_when_read_in_initialization_mode(demo):
    corner = demo.value_reference("corner")
    demo.setup_experiment(0.0)
    demo.enter_initialization_mode()
    assert demo.get_real([corner])[0] == pytest.approx(1 / (2 * math.pi * 0.5))
    demo.set_real([demo.value_reference("tau")], [0.25])
    assert demo.get_real([corner])[0] == pytest.approx(1 / (2 * math.pi * 0.25))
    demo.exit_initialization_mode()
    # computed once per set of values: twice above, not again on exit
    assert sum("corner frequency" in msg for msg in _logged(demo, Fmi2Status.ok)) == 2


def test_on_initialize_rejection_keeps_initialization_mode(demo):
    demo.set_real([demo.value_reference("tau")], [6.0])
    demo.set_integer([demo.value_reference("n_sub")], [4])
    demo.setup_experiment(0.0)
    demo.enter_initialization_mode()
    with pytest.raises(FmuInputError, match="too large"):
        demo.exit_initialization_mode()
    demo.set_integer([demo.value_reference("n_sub")], [1])
    demo.exit_initialization_mode()
    assert demo.state == "stepping"


@pytest.mark.parametrize("t, h, reason", [
    (0.0, 0.0, "step size"), (0.0, -0.1, "step size"), (0.0, math.nan, "step size"),
    (0.2, 0.1, "communication point"), (math.nan, 0.1, "communication point"),
])
def test_do_step_validates_its_arguments(demo, t, h, reason):
    _initialized(demo)
    with pytest.raises(FmuInputError, match=reason):
        demo.do_step(t, h)
    assert demo.time == 0.0


def test_do_step_advances_time_and_state(demo):
    _initialized(demo)
    demo.set_real([demo.value_reference("u[1]")], [1.0])
    t = 0.0
    for _ in range(3):
        assert demo.do_step(t, 0.1) is True
        t += 0.1
    assert demo.time == pytest.approx(0.3)
    assert demo.x[0] == pytest.approx(1.0 - math.exp(-0.3 / demo.tau))
    assert demo.get_integer([demo.value_reference("steps")]) == [3]
    y_ff = demo.get_real([demo.value_reference("y_ff[1]")])[0]
    assert y_ff == pytest.approx(demo.x[0] + demo.d * 1.0)
    # a communication point within the relative tolerance is accepted
    assert demo.do_step(demo.time * (1 + 1e-12), 0.1)


def test_warn_once_logs_once(demo):
    _initialized(demo)
    demo.set_boolean([demo.value_reference("hold")], [True])
    demo.do_step(0.0, 0.1)
    demo.do_step(0.1, 0.1)
    assert len(_logged(demo, Fmi2Status.warning)) == 1


def test_advance_must_return_a_boolean():
    class Sloppy(_Bare):
        def advance(self, t, h):
            return None

    slave = _initialized(Sloppy(instance_name="sloppy"))
    with pytest.raises(TypeError):
        slave.do_step(0.0, 0.1)


def test_nothing_is_settable_after_terminate(demo):
    _initialized(demo).terminate()
    with pytest.raises(FmuInputError, match="after fmi2Terminate"):
        demo.set_real([demo.value_reference("u[1]")], [1.0])


# ---------------------------------------------------------------- get / set access plans
def _element(slave, spec):
    """A variable's value read element by element, the way the access plans must agree with."""
    if spec.getter is not None:
        return spec.kind(spec.getter(spec.index))
    value = getattr(slave, spec.base)
    return spec.kind(value[spec.index] if spec.index else value)


@pytest.mark.parametrize("order", ["declared", "reversed", "shuffled", "repeated"])
def test_get_returns_each_requested_variable_in_request_order(demo, order):
    _initialized(demo)
    demo.set_real([demo.value_reference("u[1]"), demo.value_reference("u[2]")], [1.5, -2.5])
    demo.do_step(0.0, 0.1)
    demo.m = np.arange(4.0).reshape(2, 2).T      # a replaced, non-contiguous array is read as it is now
    for kind, getter in ((float, demo.get_real), (int, demo.get_integer), (bool, demo.get_boolean)):
        vrs = [vr for vr, spec in enumerate(demo.scalar_variables) if spec.kind is kind]
        vrs = {"declared": vrs, "reversed": vrs[::-1], "shuffled": vrs[1::2] + vrs[::2],
               "repeated": vrs + vrs[:2]}[order]
        expected = [_element(demo, demo.scalar_variables[vr]) for vr in vrs]
        for _ in range(2):                       # the second call uses the kept plan
            values = getter(vrs)
            assert values == expected and [type(v) for v in values] == [kind] * len(vrs)


def test_set_writes_in_place_and_in_request_order(demo):
    u = demo.u
    names = ["u[2]", "u[1]", "gain", "u[2]"]
    demo.set_real([demo.value_reference(n) for n in names], [3.0, 4.0, 2.5, 5.0])
    assert demo.u is u and demo.u.tolist() == [4.0, 5.0] and demo.gain == 2.5 and type(demo.gain) is float
    demo.set_integer([demo.value_reference("n_sub")], [3])
    assert demo.n_sub == 3 and type(demo.n_sub) is int


def test_set_into_a_matrix_and_a_partial_read():
    class Matrix(_Bare):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.declare("k", "parameter", shape=(2, 3), unit="1", start=0.0, min=-1.0, max=1.0,
                         description="Gain ({i},{j})")

    slave = Matrix(instance_name="matrix")
    vrs = [slave.value_reference(n) for n in ("k[2,3]", "k[1,2]", "k[1,3]")]
    slave.set_real(vrs, [0.5, -0.5, 0.25])
    assert slave.k.tolist() == [[0.0, -0.5, 0.25], [0.0, 0.0, 0.5]]
    assert slave.get_real(vrs[1:]) == [-0.5, 0.25] and slave.get_real(vrs[::-1]) == [0.25, -0.5, 0.5]
    with pytest.raises(FmuInputError, match="outside"):
        slave.set_real(vrs, [0.5, 1.5, 0.0])
    assert slave.k[0, 1] == -0.5


@pytest.mark.parametrize("value, reason", [
    (math.nan, "not finite"), (-math.inf, "not finite"), ("heavy", "not a number"), (None, "not a number"),
    (100.5, "outside"), (-100.5, "outside"),
])
def test_every_bad_real_is_rejected_also_with_a_kept_plan(demo, value, reason):
    vrs = [demo.value_reference("u[1]"), demo.value_reference("u[2]")]
    demo.set_real(vrs, [1.0, 2.0])
    with pytest.raises(FmuInputError, match=reason):
        demo.set_real(vrs, [3.0, value])
    assert demo.u.tolist() == [1.0, 2.0]


def test_value_count_must_match(demo):
    with pytest.raises(FmuInputError, match="1 values given for 2"):
        demo.set_real([demo.value_reference("u[1]"), demo.value_reference("u[2]")], [1.0])


def test_state_checks_apply_to_a_kept_plan(demo):
    tau = [demo.value_reference("tau")]
    demo.set_real(tau, [1.0])
    _initialized(demo)
    with pytest.raises(FmuInputError, match="fixed parameter"):
        demo.set_real(tau, [1.0])
    demo.terminate()
    with pytest.raises(FmuInputError, match="after fmi2Terminate"):
        demo.set_real([demo.value_reference("gain")], [1.0])


# ---------------------------------------------------------------- modelDescription
def test_model_structure_lists_direct_dependencies(demo):
    root = demo.to_xml()
    index = {v.get("name"): i + 1 for i, v in enumerate(root.find("ModelVariables"))}
    outputs = {int(u.get("index")): u.get("dependencies") for u in root.find("ModelStructure/Outputs")}
    assert outputs[index["x[1]"]] == ""
    assert outputs[index["y_ff[2]"]] == f"{index['u[1]']} {index['u[2]']}"
    initial = [int(u.get("index")) for u in root.find("ModelStructure/InitialUnknowns")]
    assert initial == sorted(list(outputs) + [index["corner"]])


def test_start_values_follow_the_instance(demo):
    demo.u[1] = 2.5
    root = demo.to_xml()
    u2 = next(v for v in root.find("ModelVariables") if v.get("name") == "u[2]")
    assert u2.find("Real").get("start") == "2.5" and u2.get("causality") == "input"
    assert root.find("DefaultExperiment").get("stepSize") == "0.01"
    # the guid identifies the interface: equal for equal declarations, new when a start value changes
    fresh = DemoSlave(instance_name="fresh").to_xml().get("guid")
    assert fresh == DemoSlave(instance_name="other").to_xml().get("guid") != root.get("guid")


def test_demo_fmu_validates(demo_fmu):
    assert validate_fmu(str(demo_fmu)) == []
    root = ET.fromstring(zipfile.ZipFile(demo_fmu).read("modelDescription.xml"))
    assert root.get("generationTool").startswith("flexarm-cosim 0.1.0")
    assert all(v.get("description") for v in root.find("ModelVariables"))


# ---------------------------------------------------------------- inside the FMU (fmpy, loader, pythonfmu)
def test_rejected_input_is_fmi2_error_and_instance_stays_usable(demo_fmu, tmp_path):
    fmu = FmpyInstance(demo_fmu, tmp_path)
    fmu.initialize()
    u1, x1 = fmu.vr("u[1]"), fmu.vr("x[1]")
    assert status_of(fmu.slave.setReal, [u1], [math.nan]) == FMI_ERROR
    assert any(status == FMI_ERROR and "u[1]" in text and "nan" in text for status, _, text in fmu.messages)
    assert status_of(fmu.slave.setReal, [fmu.vr("tau")], [1.0]) == FMI_ERROR
    assert status_of(fmu.slave.doStep, 5.0, 0.1) == FMI_ERROR
    fmu.slave.setReal([u1], [1.0])
    fmu.slave.doStep(0.0, 0.1)
    assert fmu.slave.getReal([x1])[0] == pytest.approx(1.0 - math.exp(-0.1 / 0.5))
    fmu.close()


def test_outputs_are_readable_in_initialization_mode_through_the_binary(demo_fmu, tmp_path):
    fmu = FmpyInstance(demo_fmu, tmp_path)
    fmu.slave.setupExperiment(startTime=0.0)
    fmu.slave.enterInitializationMode()
    fmu.slave.setReal([fmu.vr("u[1]")], [2.0])
    assert fmu.slave.getReal([fmu.vr("corner"), fmu.vr("y_ff[1]")]) == pytest.approx([1 / (2 * math.pi * 0.5), 0.2])
    fmu.slave.exitInitializationMode()
    fmu.close()


def test_diverging_step_is_discarded(demo_fmu, tmp_path):
    fmu = FmpyInstance(demo_fmu, tmp_path)
    fmu.initialize()
    fmu.slave.setReal([fmu.vr("gain"), fmu.vr("u[1]")], [10.0, 100.0])
    assert status_of(fmu.slave.doStep, 0.0, 1.0) == FMI_DISCARD
    fmu.close()


def test_reset_restores_start_values(demo_fmu, tmp_path):
    fmu = FmpyInstance(demo_fmu, tmp_path)
    fmu.initialize()
    vrs = [fmu.vr("u[1]"), fmu.vr("x[1]")]
    fmu.slave.setReal(vrs[:1], [3.0])
    fmu.slave.doStep(0.0, 0.1)
    fmu.slave.reset()
    assert fmu.slave.getReal(vrs) == [0.0, 0.0]
    fmu.initialize()
    fmu.slave.doStep(0.0, 0.1)
    fmu.close()


def test_instances_are_independent(demo_fmu, tmp_path):
    first, second = FmpyInstance(demo_fmu, tmp_path, "first"), FmpyInstance(demo_fmu, tmp_path, "second")
    for fmu, u in ((first, 1.0), (second, -2.0)):
        fmu.initialize()
        fmu.slave.setReal([fmu.vr("u[1]")], [u])
        fmu.slave.doStep(0.0, 0.1)
    assert second.slave.getReal([second.vr("x[1]")])[0] == pytest.approx(
        -2.0 * first.slave.getReal([first.vr("x[1]")])[0])
    first.close()
    second.close()


def test_repeated_instantiation_in_one_process(demo_fmu, tmp_path):
    """Each new instance, after the previous one was freed, starts from the start values and steps
    like the first: x(h) = gain u (1 - exp(-h / tau)) with gain 1, tau 0.5 s, and one step counted."""
    h = 0.1
    for k in range(4):
        fmu = FmpyInstance(demo_fmu, tmp_path, f"again{k}")
        fmu.initialize()
        x, u, steps = fmu.vr("x[1]"), fmu.vr("u[1]"), fmu.vr("steps")
        assert fmu.slave.getReal([x, u]) == [0.0, 0.0] and fmu.slave.getInteger([steps]) == [0]
        fmu.slave.setReal([u], [k + 1.0])       # a different input each time: nothing carries over
        fmu.slave.doStep(0.0, h)
        assert fmu.slave.getReal([x])[0] == pytest.approx((k + 1.0) * -math.expm1(-h / 0.5), rel=1e-12)
        assert fmu.slave.getInteger([steps]) == [1]
        fmu.close()


@pytest.mark.parametrize("logging_on", [True, False])
def test_logging_follows_the_host_but_warnings_always_pass(demo_fmu, tmp_path, logging_on):
    fmu = FmpyInstance(demo_fmu, tmp_path, logging_on=logging_on)
    fmu.initialize()
    fmu.slave.setBoolean([fmu.vr("hold")], [True])
    fmu.slave.doStep(0.0, 0.1)
    texts = {status: text for status, _, text in fmu.messages}
    assert "held constant" in texts[1]
    assert ("initialized: corner frequency 0.318 Hz (100 % of tau used)" in texts.values()) == logging_on
    fmu.close()


def test_debug_logging_categories_filter_messages(demo_fmu, tmp_path):
    fmu = FmpyInstance(demo_fmu, tmp_path, logging_on=False)
    fmu.slave.setDebugLogging(True, ["logStatusWarning"])
    fmu.initialize()
    assert not any(status == 0 for status, _, _ in fmu.messages)
    fmu.slave.reset()
    fmu.slave.setDebugLogging(True, ["logAll"])
    fmu.initialize()
    assert any(status == 0 and "corner frequency" in text for status, _, text in fmu.messages)
    fmu.close()


def test_second_terminate_is_an_error(demo):
    _initialized(demo).terminate()
    with pytest.raises(FmuInputError, match="fmi2Terminate is not allowed in state terminated"):
        demo.terminate()


def test_second_terminate_is_fmi2_error_through_the_binary(demo_fmu, tmp_path):
    fmu = FmpyInstance(demo_fmu, tmp_path)
    fmu.initialize()
    fmu.slave.terminate()
    assert status_of(fmu.slave.terminate) == FMI_ERROR
    assert any(status == FMI_ERROR and "fmi2Terminate" in text for status, _, text in fmu.messages)
    fmu.slave.reset()
    fmu.close()
