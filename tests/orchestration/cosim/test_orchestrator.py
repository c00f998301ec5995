"""The co-simulation master on the stand-in loop of tests/fmus_for_tests (and briefly on the real FMUs)."""
from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest
from fmpy.util import read_csv

from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.system import Connection, SystemSpec, VariableRef, plan_system
from flexarm.orchestration.engines.metrics import metrics_from_csv
from flexarm.orchestration.engines.runner import METRICS_JSON, RESULTS_CSV, find_fmus, run_scenario
from flexarm.orchestration.engines.scenarios import (
    CONTROLLER,
    PLANT,
    TRAJECTORY,
    loop_connections,
    make_scenario,
    paper_scenarios,
)
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.stand_ins import stand_in_dir


@pytest.fixture(scope="session")
def fakes(loop_fmus):
    return loop_fmus


@pytest.fixture(scope="session")
def stand_ins(fakes, tmp_path_factory):
    return find_fmus(stand_in_dir(fakes, tmp_path_factory.mktemp("stand_ins")))


def loop_spec(fakes, plant="FakeArm", connections=None, **fields) -> SystemSpec:
    fields.setdefault("record_outputs_of", [PLANT])
    fields.setdefault("record", [VariableRef(CONTROLLER, "e")])
    return SystemSpec(instances={TRAJECTORY: fakes["FakeTrajectory"], CONTROLLER: fakes["FakeController"],
                                 PLANT: fakes[plant]},
                      connections=loop_connections() if connections is None else connections, **fields)


class ListSink:
    """Keeps the rows in memory (a `master.RowSink` for tests)."""

    def begin(self, columns, constants):
        self.columns, self.constants, self.times, self.rows = list(columns), constants, [], []

    def row(self, time, values):
        self.times.append(time)
        self.rows.append(list(values))

    def column(self, name):
        k = self.columns.index(name)
        return np.array([r[k] for r in self.rows])


def simulate(spec, master_name, step, stop_time=2.0, output_interval=0.02):
    sink = ListSink()
    outcome = master.simulate(plan_system(spec), master=master_name, stop_time=stop_time, step=step,
                              output_interval=output_interval, sink=sink, progress=_NoBar(),
                              stop=master.StopRequest())
    return outcome, sink


class _NoBar:
    def update(self, t):
        pass

    def close(self):
        pass


# -- master algorithms ----------------------------------------------------------------------------

def test_jacobi_and_gauss_seidel_converge_to_each_other(fakes):
    gaps = []
    for step in (4e-3, 2e-3, 1e-3):
        runs = {m: simulate(loop_spec(fakes), m, step) for m in master.MASTERS}
        for outcome, sink in runs.values():
            assert outcome.status == master.COMPLETED and outcome.macro_steps == round(2.0 / step)
            assert sink.times[0] == 0.0 and sink.times[-1] == 2.0 and len(sink.times) == 101
        gap = max(np.max(np.abs(runs["jacobi"][1].column(c) - runs["gauss-seidel"][1].column(c)))
                  for c in ("plant.theta[2]", "controller.tau[2]"))
        gaps.append(gap)
    assert gaps[0] > 0.0
    # first order in the step: halving it roughly halves the gap
    assert gaps[1] < 0.65 * gaps[0] and gaps[2] < 0.65 * gaps[1]


def test_plant_steps_with_the_torque_of_the_communication_point(fakes):
    """Both masters step the plant from t_k with the controller's torque at t_k, the first step
    with the torque computed from the initial outputs: FakeArm integrates a held torque exactly,
    so every row follows from the previous one."""
    h, J, damping = 1e-3, 0.1, 0.2             # FakeArm's default J and damping
    rate, decay = damping / J, math.exp(-damping / J * h)
    for name in master.MASTERS:
        _, sink = simulate(loop_spec(fakes), name, h, stop_time=0.05, output_interval=None)
        for i in (1, 2):
            theta, omega = sink.column(f"plant.theta[{i}]"), sink.column(f"plant.theta_dot[{i}]")
            tau = sink.column(f"controller.tau[{i}]")
            assert tau[0] != 0.0
            omega_inf = tau[:-1] / damping
            expected = theta[:-1] + omega_inf * h + (omega[:-1] - omega_inf) * (1.0 - decay) / rate
            np.testing.assert_allclose(theta[1:], expected, rtol=1e-12, atol=1e-15, err_msg=name)


def test_feedthrough_order_and_plan(fakes):
    plan = plan_system(loop_spec(fakes))
    assert [plan.units[i].name for i in plan.order] == [TRAJECTORY, PLANT, CONTROLLER]
    assert plan.columns[:2] == ["trajectory.y_d[1]", "trajectory.y_d[2]"]
    # every connected output is fetched; inputs are not recorded
    assert "controller.tau[1]" in plan.columns and not any(c.startswith("plant.tau") for c in plan.columns)


def test_outputs_consistent_at_communication_points(fakes):
    """At every row the controller's feedthrough output matches the plant output of the same row."""
    for name in master.MASTERS:
        _, sink = simulate(loop_spec(fakes), name, 1e-3, stop_time=0.5)
        e = sink.column("trajectory.y_d[1]") - sink.column("plant.y[1]")
        assert np.array_equal(e, sink.column("controller.e[1]"))


# -- pre-run checks -------------------------------------------------------------------------------

def _one_line_error(spec) -> str:
    with pytest.raises(ConfigurationError) as info:
        plan_system(spec)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_wrong_connection_name(fakes):
    connections = loop_connections()
    connections[-1] = Connection(VariableRef.parse("controller.tau[2]"), VariableRef.parse("plant.tau[3]"))
    assert "has no variable 'tau[3]'" in _one_line_error(loop_spec(fakes, connections=connections))


def test_connection_from_an_input(fakes):
    connections = loop_connections() + [Connection(VariableRef.parse("plant.tau[1]"),
                                                   VariableRef.parse("controller.y_d[1]"))]
    assert "is not an output" in _one_line_error(loop_spec(fakes, connections=connections))


def test_unit_mismatch(fakes):
    message = _one_line_error(loop_spec(fakes, plant="ForceArm"))
    assert "unit mismatch" in message and "N.m" in message


def test_algebraic_loop(fakes):
    message = _one_line_error(loop_spec(fakes, plant="FeedthroughArm"))
    assert message.startswith("algebraic loop") and "plant.y[1]" in message and "controller.tau[1]" in message


def test_unconnected_input_needs_a_value(fakes):
    connections = [c for c in loop_connections() if str(c.target) != "plant.tau[2]"]
    assert "plant.tau[2] is not connected" in _one_line_error(loop_spec(fakes, connections=connections))
    spec = loop_spec(fakes, connections=connections, values={VariableRef.parse("plant.tau[2]"): "0"})
    outcome, sink = simulate(spec, "jacobi", 1e-2, stop_time=0.1)
    assert outcome.status == master.COMPLETED and np.all(sink.column("plant.theta[2]") == 0.0)


def test_bad_values(fakes):
    assert "has no variable 'm_q'" in _one_line_error(loop_spec(fakes, values={VariableRef("plant", "m_q"): "1"}))
    assert "not a finite Real" in _one_line_error(loop_spec(fakes, values={VariableRef("plant", "m_p"): "x"}))
    assert "below its minimum" in _one_line_error(loop_spec(fakes, values={VariableRef("plant", "m_p"): "-1"}))
    assert "cannot be given a value" in _one_line_error(
        loop_spec(fakes, values={VariableRef("plant", "theta[1]"): "1"}))
    assert "is connected" in _one_line_error(loop_spec(fakes, values={VariableRef("plant", "tau[1]"): "1"}))


def test_missing_and_corrupt_fmu_files(fakes, tmp_path):
    spec = loop_spec(fakes)
    spec.instances[PLANT] = tmp_path / "nowhere.fmu"
    assert "not found" in _one_line_error(spec)
    garbage = tmp_path / "garbage.fmu"
    garbage.write_bytes(b"this is not a zip archive")
    spec.instances[PLANT] = garbage
    assert "not a zip archive" in _one_line_error(spec)
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as archive:
        archive.writestr("readme.txt", "no model description")
    spec.instances[PLANT] = empty
    assert "no modelDescription.xml" in _one_line_error(spec)


def test_grid_checks():
    with pytest.raises(ConfigurationError, match="whole number of steps"):
        master.communication_grid(0.0, 1.0, 3e-3, None)
    with pytest.raises(ConfigurationError, match="output interval"):
        master.communication_grid(0.0, 1.0, 1e-3, 1.5e-3)
    assert master.communication_grid(0.0, 20.0, 1e-4, 1e-3) == (200000, 10)


# -- ends of a run ----------------------------------------------------------------------------------

def test_discard_is_a_divergence_with_rows_kept(fakes):
    spec = loop_spec(fakes, values={VariableRef("plant", "diverge_time"): "0.5055"})
    outcome, sink = simulate(spec, "gauss-seidel", 1e-3, stop_time=1.0)
    assert outcome.status == master.DIVERGED and outcome.t_end == 0.506
    assert "fmi2Discard" in outcome.message and "state out of range" in outcome.message
    # rows on the 0.02 s grid, then the last consistent point off the grid
    assert sink.times[-2:] == [0.5, 0.506]


@pytest.mark.parametrize("plant_first", [False, True])
def test_fault_stops_the_run_and_quotes_the_fmu_log(fakes, plant_first):
    """The message quotes the failing instance's own log, also when other instances were
    instantiated after it (their loggers must not receive its messages)."""
    spec = loop_spec(fakes, values={VariableRef("plant", "fail_time"): "0.3"})
    if plant_first:
        spec.instances = {PLANT: spec.instances[PLANT], **spec.instances}
    outcome, sink = simulate(spec, "jacobi", 1e-3, stop_time=1.0)
    assert outcome.status == master.FAILED and outcome.t_end == 0.3 and sink.times[-1] == 0.3
    assert outcome.message.startswith("plant returned fmi2Error from fmi2DoStep at t=0.3 s")
    assert "simulated actuator fault in the step from t=0.3 s" in outcome.message


# -- results ----------------------------------------------------------------------------------------

def test_results_reproducible_and_readable_by_fmpy(stand_ins, tmp_path):
    scenario = make_scenario(2, "proposed", 0.8, stop_time=0.5, step=1e-3, output_interval=0.01)
    first = run_scenario(scenario, tmp_path / "a", fmus=stand_ins)
    run_scenario(scenario, tmp_path / "b", fmus=stand_ins)
    data = (tmp_path / "a" / RESULTS_CSV).read_bytes()
    assert data == (tmp_path / "b" / RESULTS_CSV).read_bytes()
    assert not list((tmp_path / "a").glob(".*"))        # no temporary file left behind

    table = read_csv(tmp_path / "a" / RESULTS_CSV)
    assert table.dtype.names[0] == "time" and "plant.delta[1;2]" in table.dtype.names
    assert len(table) == 51 and table["time"][-1] == 0.5
    assert np.allclose(table["controller.e[2]"], table["trajectory.y_d[2]"] - table["plant.y[2]"], atol=1e-15)

    stored = json.loads((tmp_path / "a" / METRICS_JSON).read_text())
    assert stored["status"] == "completed" and stored["alpha"] == 0.8 and stored["case"] == 2
    assert stored["parameters"]["plant.m_p"] == "0.01" and stored["macro_steps"] == 500
    assert stored["rms_output_error"] == first["rms_output_error"]
    again = metrics_from_csv(tmp_path / "a" / RESULTS_CSV, stored["constants"])
    for key, value in again.items():
        assert stored[key] == value, key


def test_metrics_definitions(stand_ins, tmp_path):
    scenario = make_scenario(1, "lewis", stop_time=1.0, step=1e-3, output_interval=0.01,
                             overrides=(("plant.deflection_ratio_limit", "0.1"),))
    metrics = run_scenario(scenario, tmp_path, fmus=stand_ins)
    table = read_csv(tmp_path / RESULTS_CSV)
    e2 = table["controller.e[2]"]
    assert metrics["rms_output_error"][1] == pytest.approx(math.sqrt(np.mean(e2 ** 2)), rel=1e-12)
    tail = table["time"] >= 0.75
    assert metrics["tail_max_output_error"][1] == pytest.approx(np.max(np.abs(e2[tail])), rel=1e-12)
    assert metrics["peak_torque"][1] == pytest.approx(np.max(np.abs(table["controller.tau[2]"])))
    ratio = np.maximum(table["plant.deflection_ratio[1]"], table["plant.deflection_ratio[2]"])
    assert metrics["t_invalid"] == table["time"][np.argmax(ratio > 0.1)]
    assert metrics["peak_mode"] == [0.0, 0.0]


def test_paper_scenarios():
    runs = paper_scenarios(stop_time=1.0)
    assert [(s.case, s.controller, s.alpha) for s in runs] == [
        (1, "lewis", 1.0), (1, "proposed", 1.0), (2, "lewis", 1.0),
        (2, "proposed", 1.0), (2, "proposed", 0.8), (2, "proposed", 0.5)]
    values = {str(k): v for k, v in runs[-1].values().items()}
    assert values == {"plant.m_p": "0.01", "plant.J_p": "0.0005", "plant.damping": "0.6", "plant.alpha": "0.5"}


def test_short_run_of_the_real_fmus(fmu_dir, tmp_path):
    needed = {"TipTrajectory", "NNTipController", "FlexibleArm"}
    if not needed <= set(fmu_dir):
        pytest.skip(f"project FMUs not built yet: {sorted(needed - set(fmu_dir))}")
    scenario = make_scenario(1, "proposed", stop_time=0.01, step=1e-4)
    metrics = run_scenario(scenario, tmp_path, fmus=fmu_dir)
    assert metrics["status"] == "completed", metrics["message"]
    names = read_csv(tmp_path / RESULTS_CSV).dtype.names
    assert {"plant.y_tip[1]", "controller.e[2]", "controller.W_norm", "plant.delta[2;4]"} <= set(names)
