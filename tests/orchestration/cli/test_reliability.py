"""Bad input and unstable runs, through FMI and through the command line: every mistake a host or a user
can make ends in fmi2Error (fmi2Discard where FMI says so: a step the FMU could not complete) with a
log message, or in a one-line error of ``flexarm``; never in a crash or a silent non-finite output.

Not tested: a call after fmi2FreeInstance. FMI 2.0 (section 2.1.5) ends the instance there, so any later
call passes a dangling handle, and fmpy's ``freeInstance`` also unloads the FMU's shared library: the
call would jump into unmapped code and kill the test process. No FMU can answer it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.util import read_csv
from fmpy_host import FmpyInstance, status_of
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from flexarm.orchestration import cli
from flexarm.orchestration.cli import exit_codes
from flexarm.orchestration.cosim.recorder import CsvRecorder
from flexarm.orchestration.engines.runner import METRICS_JSON, RESULTS_CSV, find_fmus, run_scenario, write_json
from flexarm.orchestration.engines.scenarios import STEP_CONTROL_MASTER, make_scenario
from flexarm.orchestration.errors import DIVERGED, FAILED, ConfigurationError
from flexarm.orchestration.packaging.stand_ins import stand_in_dir

MODELS = ("FlexibleArm", "NNTipController", "LewisNNController", "TipTrajectory")
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
NON_FINITE = (math.nan, math.inf, -math.inf)
#: Bound used for a side of a range the modelDescription leaves open (the draws must be finite).
OPEN_BOUND = 1e6
#: Largest Integer parameter drawn above its minimum when no maximum is declared (e.g. hidden neurons).
OPEN_INTEGER_SPAN = 8
STEP = 1e-4
#: No shrinking: each example costs FMU calls, and the failing example is reported as drawn.
EXAMPLE_PHASES = (Phase.explicit, Phase.generate)


def _settable(md):
    return [v for v in md.modelVariables if v.causality in ("parameter", "input") and v.type in ("Real", "Integer")]


def _real_outputs(md):
    return [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def _new_errors(fmu, since):
    return [text for status, _, text in fmu.messages[since:] if status >= ERROR]


def _assert_error(fmu, call, *args, naming=None):
    """`call` returns fmi2Error and logs at least one error line (naming the variable if given)."""
    since = len(fmu.messages)
    assert status_of(call, *args) == ERROR, (call, args)
    errors = _new_errors(fmu, since)
    assert errors, f"{call.__name__}{args}: fmi2Error without a log message"
    if naming is not None:
        assert any(naming in text for text in errors), errors


def _out_of_range(v):
    """Values just outside the declared [min, max] of `v`."""
    values = []
    if v.min is not None:
        values.append(float(v.min) - 1.0 - abs(float(v.min)))
    if v.max is not None:
        values.append(float(v.max) + 1.0 + abs(float(v.max)))
    return [int(x) for x in values] if v.type == "Integer" else values


# -- (a) bad values and calls through FMI ------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_bad_values_are_errors_and_change_nothing(fmu_dir, tmp_path, model):
    fmu = FmpyInstance(fmu_dir[model], tmp_path)
    md, slave = fmu.model_description, fmu.slave
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    for v in _settable(md):
        setter = slave.setReal if v.type == "Real" else slave.setInteger
        getter = slave.getReal if v.type == "Real" else slave.getInteger
        before = getter([v.valueReference])
        for value in (NON_FINITE if v.type == "Real" else ()) + tuple(_out_of_range(v)):
            _assert_error(fmu, setter, [v.valueReference], [value], naming=v.name)
        assert getter([v.valueReference]) == before, v.name
    slave.exitInitializationMode()            # the rejected calls left the instance usable
    slave.doStep(0.0, STEP)
    assert all(math.isfinite(x) for x in slave.getReal(_real_outputs(md)))
    fmu.close()


@pytest.mark.parametrize("model", MODELS)
def test_calls_out_of_place_are_errors_and_the_instance_goes_on(fmu_dir, tmp_path, model):
    fmu = FmpyInstance(fmu_dir[model], tmp_path)
    md, slave = fmu.model_description, fmu.slave
    _assert_error(fmu, slave.doStep, 0.0, STEP)                       # before initialization
    _assert_error(fmu, slave.exitInitializationMode)                  # before entering it
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    _assert_error(fmu, slave.enterInitializationMode)                 # twice
    _assert_error(fmu, slave.doStep, 0.0, STEP)                       # during initialization
    slave.exitInitializationMode()
    for v in (v for v in _settable(md) if v.causality == "parameter" and v.variability == "fixed"):
        setter, value = (slave.setReal, float(v.start)) if v.type == "Real" else (slave.setInteger, int(v.start))
        _assert_error(fmu, setter, [v.valueReference], [value], naming=v.name)   # even its own value
    for t, h in ((0.0, 0.0), (0.0, -STEP), (0.0, math.nan), (0.0, math.inf), (0.5, STEP), (-STEP, STEP),
                 (math.nan, STEP)):
        _assert_error(fmu, slave.doStep, t, h)
    slave.doStep(0.0, STEP)
    assert all(math.isfinite(x) for x in slave.getReal(_real_outputs(md)))
    slave.terminate()
    _assert_error(fmu, slave.doStep, STEP, STEP)                      # after termination
    slave.freeInstance()


@pytest.mark.parametrize("model", [m for m in MODELS if m != "TipTrajectory"])   # the trajectory has no inputs
def test_huge_finite_inputs_give_finite_outputs_or_a_reported_failure(fmu_dir, tmp_path, model):
    fmu = FmpyInstance(fmu_dir[model], tmp_path)
    md, slave = fmu.model_description, fmu.slave
    fmu.initialize()
    inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    slave.setReal(inputs, [(-1.0) ** k * 1e300 for k in range(len(inputs))])
    since = len(fmu.messages)
    status = status_of(slave.doStep, 0.0, STEP)
    assert status in (OK, DISCARD, ERROR)
    if status != OK:
        assert fmu.messages[since:], "a step refused without a log message"
    outputs = slave.getReal(_real_outputs(md))
    assert all(math.isfinite(x) for x in outputs), outputs
    fmu.close()


# -- (a) bad values through the command line --------------------------------------------------------------

@pytest.mark.parametrize("arguments, fragment", [
    (["--set", "plant.m_p=nan"], "plant.m_p"),
    (["--set", "plant.m_p=inf"], "plant.m_p"),
    (["--set", "plant.damping=-1e300"], "below its minimum"),
    (["--alpha", "1.5"], "above its maximum"),
    (["--set", "plant.N[1]=7"], "plant.N[1]"),
    (["--set", "controller.Kp[1]=-1"], "controller.Kp[1]"),
    (["--set", "plant.theta0[1]=1e400"], "plant.theta0[1]"),
    (["--stop-time", "nan"], "stop time"),
    (["--stop-time", "-1"], "stop time"),
    (["--step", "0"], "step"),
    (["--step=-1e-4"], "step"),
    (["--step", "inf"], "step"),
])
def test_cli_rejects_bad_values_in_one_line(fmu_dir, tmp_path, capsys, arguments, fragment):
    fmus = Path(next(iter(fmu_dir.values()))).parent
    code = cli.main(["run", "--case", "1", "--controller", "proposed", "--stop-time", "0.01", "--quiet",
                     "--fmus", str(fmus), "--out", str(tmp_path), *arguments])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == exit_codes.EXIT_CONFIGURATION
    assert len(err) == 1 and err[0].startswith("flexarm: error: ") and fragment in err[0], err
    assert not (tmp_path / RESULTS_CSV).exists()


# -- (b) random finite inputs and parameters in their declared ranges -------------------------------------

def _value_strategy(v):
    """The start value or any value of the declared range (open sides bounded, see OPEN_BOUND)."""
    if v.type == "Integer":
        low = int(v.min) if v.min is not None else -int(OPEN_BOUND)
        high = int(v.max) if v.max is not None else max(low, int(v.start)) + OPEN_INTEGER_SPAN
        return st.one_of(st.just(int(v.start)), st.integers(low, high))
    low = float(v.min) if v.min is not None else -OPEN_BOUND
    high = float(v.max) if v.max is not None else OPEN_BOUND
    return st.one_of(st.just(float(v.start)), st.floats(low, high, allow_nan=False, allow_infinity=False))


_instances = {}


def _reused_instance(fmu_dir, tmp_path_factory, model):
    """One instance per model for all examples, reset before each (fmi2Reset: a fresh slave)."""
    if model not in _instances:
        _instances[model] = FmpyInstance(fmu_dir[model], tmp_path_factory.mktemp(f"property_{model}"))
    fmu = _instances[model]
    fmu.slave.reset()
    fmu.messages.clear()
    return fmu


@pytest.mark.parametrize("model", [
    "FlexibleArm",
    *MODELS[1:]])
def test_random_values_in_range_give_finite_outputs_or_an_error(fmu_dir, tmp_path_factory, model):
    md = read_model_description(str(fmu_dir[model]))
    parameters = [v for v in _settable(md) if v.causality == "parameter"]
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    outputs = _real_outputs(md)
    finite = st.floats(-OPEN_BOUND, OPEN_BOUND, allow_nan=False, allow_infinity=False)

    @settings(max_examples=6, deadline=None, database=None, derandomize=True, phases=EXAMPLE_PHASES,
              suppress_health_check=[HealthCheck.too_slow])
    @given(values=st.tuples(*[_value_strategy(v) for v in parameters]),
           signals=st.lists(st.tuples(*[finite for _ in inputs]), min_size=3, max_size=3))
    def check(values, signals):
        fmu = _reused_instance(fmu_dir, tmp_path_factory, model)
        slave = fmu.slave

        def refused(call, *args) -> bool:
            """True when the call returned a status above fmi2Warning, which must come with a log line."""
            since = len(fmu.messages)
            status = status_of(call, *args)
            if status == FATAL:         # FMI allows no further call, not even fmi2FreeInstance: abandon it
                del _instances[model]
            assert status in (OK, DISCARD, ERROR), (call.__name__, args, status, fmu.messages[since:])
            if status != OK:
                assert [m for m in fmu.messages[since:] if m[0] >= DISCARD], "refused without a log message"
            return status != OK

        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        for v, value in zip(parameters, values):
            setter = slave.setReal if v.type == "Real" else slave.setInteger
            if refused(setter, [v.valueReference], [value]):
                return
        if refused(slave.exitInitializationMode):
            return
        for k, signal in enumerate(signals):
            if inputs and refused(slave.setReal, [v.valueReference for v in inputs], list(signal)):
                return
            if refused(slave.doStep, k * STEP, STEP):
                return
            values_out = slave.getReal(outputs)
            assert all(math.isfinite(x) for x in values_out), dict(zip(outputs, values_out))

    check()


# -- (c) an unstable run is detected and its rows are kept ------------------------------------------------

def _assert_kept_up_to_the_end(out_dir: Path, metrics, stop_time: float):
    table = read_csv(out_dir / RESULTS_CSV)
    assert metrics["t_end"] < stop_time and table["time"][-1] == metrics["t_end"]
    assert all(np.all(np.isfinite(table[name])) for name in table.dtype.names)
    assert (out_dir / METRICS_JSON).is_file() and metrics["message"]


def test_blown_up_gains_end_the_run_as_diverged_with_its_rows(fmu_dir, tmp_path):
    """A 1e6 N m relay held over each step by an explicit master (the implicit one slides on it)."""
    scenario = make_scenario(1, "proposed", 0.0, stop_time=0.05, master="gauss-seidel",
                             overrides=(("controller.Kp[1]", "1e6"), ("controller.Kp[2]", "1e6")))
    metrics = run_scenario(scenario, tmp_path, fmus=fmu_dir)
    assert metrics["status"] in (DIVERGED, FAILED), metrics["message"]
    _assert_kept_up_to_the_end(tmp_path, metrics, scenario.stop_time)


def test_a_non_finite_output_ends_the_run_as_diverged(loop_fmus, tmp_path):
    """The stand-in arm reports nothing wrong: the master itself notices the overflow."""
    fmus = find_fmus(stand_in_dir(loop_fmus, tmp_path / "fmus"))
    scenario = make_scenario(1, "proposed", stop_time=1.0, step=1e-3, overrides=(("controller.Kp", "1e308"),))
    metrics = run_scenario(scenario, tmp_path / "out", fmus=fmus)
    assert metrics["status"] == DIVERGED and "became non-finite" in metrics["message"]
    _assert_kept_up_to_the_end(tmp_path / "out", metrics, scenario.stop_time)


# -- (d) results written atomically and reproducibly ------------------------------------------------------

def test_results_appear_under_their_name_only_when_complete(tmp_path):
    path = tmp_path / RESULTS_CSV
    path.write_text("an earlier run\n")
    recorder = CsvRecorder(path, ["a.x", "a.y"])
    recorder.write(0.0, [1.0, 2.0])
    recorder.write(0.1, [1.5, float("nan")])
    assert path.read_text() == "an earlier run\n"         # the old file stays whole while the new one grows
    recorder.close()
    assert path.read_text() == '"time","a.x","a.y"\n0.0,1.0,2.0\n0.1,1.5,nan\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == [RESULTS_CSV]

    write_json(tmp_path / METRICS_JSON, {"t": 1.5, "bad": math.inf, "nested": [math.nan, 1]})
    assert (tmp_path / METRICS_JSON).read_text() == '{\n  "t": 1.5,\n  "bad": null,\n  "nested": [\n    null,\n' \
                                                    '    1\n  ]\n}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([RESULTS_CSV, METRICS_JSON])


def test_real_loop_results_are_byte_reproducible(fmu_dir, tmp_path):
    scenario = make_scenario(2, "proposed", 0.8, stop_time=0.003)
    first = run_scenario(scenario, tmp_path / "a", fmus=fmu_dir)
    second = run_scenario(scenario, tmp_path / "b", fmus=fmu_dir)
    assert (tmp_path / "a" / RESULTS_CSV).read_bytes() == (tmp_path / "b" / RESULTS_CSV).read_bytes()
    first.pop("wall_time_s"), second.pop("wall_time_s")
    assert first == second


# -- (e) communication step control -------------------------------------------------------------------

@pytest.fixture(scope="module")
def stand_ins(loop_fmus, tmp_path_factory):
    return find_fmus(stand_in_dir(loop_fmus, tmp_path_factory.mktemp("stand_ins")))


def _stand_in_run(stand_ins, out_dir, step, **options):
    """A short stand-in run, with the master of step control also at fixed steps (for comparisons)."""
    options.setdefault("output_interval", 1e-2)
    options.setdefault("master", STEP_CONTROL_MASTER)
    scenario = make_scenario(1, "proposed", stop_time=0.2, step=step, **options)
    return run_scenario(scenario, out_dir, fmus=stand_ins), read_csv(out_dir / RESULTS_CSV)


def test_loose_step_control_repeats_the_half_step_run_bit_for_bit(stand_ins, tmp_path):
    """Every step is accepted with its two halves, which restore and repeat exactly what a run at h/2 does."""
    metrics, controlled = _stand_in_run(stand_ins, tmp_path / "controlled", 1e-2, step_tolerance=1e6)
    _, half = _stand_in_run(stand_ins, tmp_path / "half", 5e-3)
    control = metrics["step_control"]
    assert metrics["status"] == "completed" and control["rejected_steps"] == 0
    assert control["accepted_steps"] == metrics["macro_steps"] == 20
    assert control["smallest_step"] == control["largest_step"] == 1e-2
    assert controlled.dtype.names == half.dtype.names and len(controlled) == 21
    for name in controlled.dtype.names:
        np.testing.assert_array_equal(controlled[name], half[name], err_msg=name)


def test_tight_step_control_shortens_the_steps_and_is_more_accurate(stand_ins, tmp_path):
    _, reference = _stand_in_run(stand_ins, tmp_path / "reference", 1e-2 / 64)
    _, fixed = _stand_in_run(stand_ins, tmp_path / "fixed", 1e-2)
    metrics, controlled = _stand_in_run(stand_ins, tmp_path / "controlled", 1e-2, step_tolerance=1e-4)
    control = metrics["step_control"]
    assert metrics["status"] == "completed" and control["rejected_steps"] > 0
    assert control["smallest_step"] < 1e-2 and metrics["macro_steps"] > 20
    np.testing.assert_array_equal(controlled["time"], reference["time"])     # the output grid is kept

    def error(table):
        return max(np.max(np.abs(table[c] - reference[c])) for c in ("plant.theta[1]", "plant.theta[2]"))

    assert error(controlled) < error(fixed) / 4


def test_a_discarded_step_is_halved_and_the_step_grows_again(stand_ins, tmp_path):
    metrics, table = _stand_in_run(stand_ins, tmp_path, 1e-2, step_tolerance=1e6,
                                   overrides=(("plant.max_step", "3e-3"),))
    control = metrics["step_control"]
    assert metrics["status"] == "completed"
    assert control["smallest_step"] == control["largest_step"] == pytest.approx(2.5e-3)
    # 1e-2 and 5e-3 refused first; then in each output interval of 1e-2 the step grown back to 5e-3 is
    # tried and refused before each of the first three steps of 2.5e-3 (the fourth ends on the output point)
    assert control["accepted_steps"] == 80 and control["rejected_steps"] == 1 + 20 * 3
    assert len(table) == 21 and table["time"][-1] == 0.2


def test_a_step_refused_at_every_size_ends_the_run_as_diverged(stand_ins, tmp_path):
    metrics, table = _stand_in_run(stand_ins, tmp_path, 1e-2, step_tolerance=1e6,
                                   overrides=(("plant.diverge_time", "0.05"),))
    assert metrics["status"] == DIVERGED and metrics["t_end"] == 0.05 == table["time"][-1]
    assert "refused at the smallest step" in metrics["message"] and "plant" in metrics["message"]
    assert metrics["step_control"]["rejected_steps"] == 11      # 1e-2, 5e-3, ... down to 1e-2 / 2^10


def test_step_control_settings_are_checked(stand_ins, tmp_path):
    with pytest.raises(ConfigurationError, match="co-simulation engine only"):
        make_scenario(1, "proposed", engine="monolithic", step_tolerance=1e-3)
    with pytest.raises(ConfigurationError, match="tolerances > 0"):
        _stand_in_run(stand_ins, tmp_path, 1e-2, step_tolerance=0.0)
    assert not (tmp_path / RESULTS_CSV).exists()


def test_step_control_of_the_paper_loop_through_the_cli(fmu_dir, tmp_path, capsys):
    fmus = Path(next(iter(fmu_dir.values()))).parent
    code = cli.main(["run", "--case", "2", "--controller", "proposed", "--stop-time", "0.002", "--quiet",
                     "--step-control", "1e-3", "--fmus", str(fmus), "--out", str(tmp_path)])
    assert code == exit_codes.EXIT_OK, capsys.readouterr().err
    metrics = json.loads((tmp_path / METRICS_JSON).read_text())
    assert metrics["status"] == "completed" and metrics["step_control"]["rtol"] == 1e-3
    assert metrics["step_control"]["compared"] == ["plant"] and metrics["macro_steps"] >= 20
    assert read_csv(tmp_path / RESULTS_CSV)["time"][-1] == 0.002
