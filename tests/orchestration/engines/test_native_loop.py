"""The monolithic engine's compiled twins (engines/native) against the Python they mirror."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy.util import read_csv

from flexarm.orchestration.cosim.master import StopRequest
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines import monolithic, native_loop
from flexarm.orchestration.engines.closed_loop import SMOOTH, ClosedLoop, Mode, configured_slaves
from flexarm.orchestration.engines.runner import ResultSink
from flexarm.orchestration.engines.scenarios import make_scenario

pytestmark = pytest.mark.skipif(native_loop.library() is None, reason="no C compiler: only the Python twins exist")

ANGLES = ("plant.theta[", "plant.y[", "plant.y_tip[")
SCENARIOS = {
    "case 1 proposed": make_scenario(1, "proposed", 0.3),
    "case 2 proposed, torque limit": make_scenario(2, "proposed", 0.0, overrides=(("controller.tau_max", "50"),)),
    "case 1 proposed, quintic, N = (3, 1)": make_scenario(1, "proposed", 0.7, overrides=(
        ("trajectory.profile", "3"), ("plant.N[1]", "3"), ("plant.N[2]", "1"))),
    "case 2 proposed, step profile": make_scenario(2, "proposed", 0.5, overrides=(("trajectory.profile", "1"),)),
    "case 1 lewis": make_scenario(1, "lewis", 1.0),
    "case 2 lewis, sinusoid, h = 3": make_scenario(2, "lewis", 0.2, overrides=(
        ("trajectory.profile", "2"), ("controller.h", "3"), ("controller.tau_max", "30"))),
    "case 1 proposed, boundary layer": make_scenario(1, "proposed", 0.0, overrides=(("controller.phi", "0.01"),)),
}
SWITCHING_MODES = [Mode((1.0, -1.0), (False, False)), Mode((1.0, -1.0), (True, False)),
                   Mode((-1.0, 1.0), (False, True)), Mode((1.0, 1.0), (True, True))]


def relative_difference(a, b):
    a, b = np.nan_to_num(np.asarray(a, float), posinf=0.0), np.nan_to_num(np.asarray(b, float), posinf=0.0)
    return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_right_hand_side_switching_functions_and_signals_agree(name, fmu_dir):
    """One C call per evaluation gives ClosedLoop's derivative, torque, switching functions, sliding
    margins and recorded columns, in every mode, with and without the trajectory's left limit."""
    scenario = SCENARIOS[name]
    slaves = configured_slaves(scenario)
    python, compiled = ClosedLoop(slaves, native=False), ClosedLoop(slaves)
    assert python.compiled is None and compiled.compiled is not None
    columns = plan_system(scenario.system(fmu_dir)).columns
    record_python, record_compiled = python.recorder(columns), compiled.recorder(columns)
    rng = np.random.default_rng(7)
    modes = SWITCHING_MODES if python.switching else [SMOOTH]
    worst = dict.fromkeys(("derivative", "torque", "switching", "columns"), 0.0)
    for _ in range(60):
        s = python.s0 + rng.normal(scale=0.2, size=python.s0.size)
        t = rng.uniform(0.0, 6.0)
        for left_limit in (None, t - 1e-3):
            python.left_limit = compiled.left_limit = left_limit
            for mode in modes:
                worst["derivative"] = max(worst["derivative"], relative_difference(
                    compiled.derivative(t, s, mode), python.derivative(t, s, mode)))
                worst["torque"] = max(worst["torque"], relative_difference(
                    compiled.torque(t, s, mode), python.torque(t, s, mode)))
                if python.switching:
                    worst["switching"] = max(worst["switching"], relative_difference(
                        compiled.compiled.switching_functions(t, s, mode, left_limit),
                        python.switching_functions(t, s, mode)))
                if left_limit is None:               # rows are recorded with the trajectory at t itself
                    worst["columns"] = max(worst["columns"], relative_difference(
                        record_compiled(t, s, mode), record_python(t, s, mode)))
    # the margins tau - (g - Kp) subtract numbers of order Kp = 160: 1e-10 relative is a few ulp of them
    assert worst["switching"] <= 1e-10, worst
    assert max(worst["derivative"], worst["torque"], worst["columns"]) <= 1e-11, worst


def test_divergence_rule_agrees():
    loop = ClosedLoop(configured_slaves(make_scenario(1, "proposed", 1.0)))
    s = loop.s0.copy()
    for value, diverged in ((0.0, False), (1e3, True), (np.nan, True)):
        s[2] = value                                  # first mode of link 1
        assert loop.compiled.diverged(s) == diverged == (loop.divergence(s) is not None)


def _run(scenario, fmu_dir, out_dir, **options):
    sink = ResultSink(out_dir)
    try:
        outcome = monolithic.simulate(scenario, fmu_dir, sink, NoProgress(), StopRequest(), **options)
    finally:
        sink.close()
    return outcome, read_csv(out_dir / "results.csv")


def _largest_difference(a, b, prefixes):
    assert np.array_equal(a["time"], b["time"])
    return max(float(np.max(np.abs(a[n] - b[n]))) for n in a.dtype.names if n.startswith(prefixes))


@pytest.mark.parametrize("output_interval, capacity", [(None, native_loop.ROW_CAPACITY), (1e-4, 7)])
def test_compiled_loop_follows_its_python_twin(fmu_dir, tmp_path, monkeypatch, output_interval, capacity):
    """Case 1, proposed law, over the start (joint 2 chatters, then slides at t ~ 0.01 s; joint 1 relays):
    the C loop takes the steps scipy's RK45 takes on the Python closed loop, with the same events and
    decisions. The angles agree to 1e-9 rad; rates right after an event differ more, by the jump of the
    acceleration (Kp / M, about 1e6 rad/s^2) times the difference of the located event times (1e-14 s
    resolution). A row buffer of 7 rows makes steps end with rows pending (written at the next call)."""
    monkeypatch.setattr(native_loop, "ROW_CAPACITY", capacity)
    scenario = make_scenario(1, "proposed", 0.0, engine="monolithic", stop_time=0.02, output_interval=output_interval)
    outcome_c, table_c = _run(scenario, fmu_dir, tmp_path / "c")
    outcome_py, table_py = _run(scenario, fmu_dir, tmp_path / "py", method="RK45", native=False)
    assert outcome_c.status == outcome_py.status == "completed"
    assert outcome_c.macro_steps == outcome_py.macro_steps > 100
    assert len(table_c) == (201 if output_interval else 21)
    assert _largest_difference(table_c, table_py, ANGLES) <= 1e-9
    assert _largest_difference(table_c, table_py, ("controller.W_norm", "controller.V_norm")) <= 1e-9
    assert np.ptp(table_c["controller.tau[2]"]) > 200.0        # the relay of Kp sgn(e) is in the window


def test_compiled_rhs_keeps_the_smooth_law_on_its_result(fmu_dir, tmp_path):
    """Lewis's law runs on scipy's Radau with the C right-hand side. The right-hand sides agree to 1e-13;
    that changes Radau's adaptive steps a little (one step in about 140 here), so the results differ at
    the level of the solver's own error, far below its tolerance (rtol 1e-6) in rad."""
    scenario = make_scenario(1, "lewis", 0.0, engine="monolithic", stop_time=0.05)
    outcome_c, table_c = _run(scenario, fmu_dir, tmp_path / "c")
    outcome_py, table_py = _run(scenario, fmu_dir, tmp_path / "py", native=False)
    assert outcome_c.status == outcome_py.status == "completed"
    assert abs(outcome_c.macro_steps - outcome_py.macro_steps) <= 2
    assert _largest_difference(table_c, table_py, ANGLES) <= 1e-8


@pytest.mark.slow
def test_rk45_is_closer_to_a_converged_solution_than_lsoda(fmu_dir, tmp_path):
    """The switching law's integrator: RK45 (the default, compiled) and LSODA (the former default) at the
    engine's tolerances against RK45 at tolerances a thousand times tighter, over the chattering start of
    case 1. RK45's angles are within 1e-5 rad of the converged solution and closer to it than LSODA's."""
    scenario = make_scenario(1, "proposed", 0.0, engine="monolithic", stop_time=0.1)
    _, reference = _run(scenario, fmu_dir, tmp_path / "ref", rtol=monolithic.RTOL * 1e-3, atol=monolithic.ATOL * 1e-3)
    _, rk45 = _run(scenario, fmu_dir, tmp_path / "rk45")
    _, lsoda = _run(scenario, fmu_dir, tmp_path / "lsoda", method="LSODA")
    error_rk45, error_lsoda = (_largest_difference(t, reference, ANGLES) for t in (rk45, lsoda))
    assert error_rk45 < 1e-5 and error_rk45 < error_lsoda, (error_rk45, error_lsoda)
