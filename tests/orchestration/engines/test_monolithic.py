"""The monolithic engine: the loop as one ODE, against the co-simulation of the same scenarios."""
from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy.util import read_csv

from flexarm.orchestration import cli
from flexarm.orchestration.cosim.master import StopRequest
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.engines import monolithic
from flexarm.orchestration.engines.closed_loop import SLIDING_OMEGA, ClosedLoop, Mode, configured_slaves
from flexarm.orchestration.engines.monolithic import loop_eigenvalue_estimate
from flexarm.orchestration.engines.runner import ResultSink, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import COMPLETED, DIVERGED, ConfigurationError


def _table(out_dir):
    return read_csv(out_dir / "results.csv")


def _max_difference(a, b, prefixes):
    names = [n for n in a.dtype.names if n.startswith(prefixes)]
    assert names and np.array_equal(a["time"], b["time"])
    return max(float(np.max(np.abs(a[n] - b[n]))) for n in names)


def test_cli_monolithic_run_writes_the_cosimulation_columns(fmu_dir, tmp_path):
    fmus = next(iter(fmu_dir.values())).parent
    common = ["run", "--case", "1", "--controller", "proposed", "--alpha", "0", "--stop-time", "0.004",
              "--fmus", str(fmus), "--quiet", "--record", "plant.f", "--record", "controller.Kp"]
    assert cli.main(common + ["--engine", "monolithic", "--out", str(tmp_path / "mono")]) == 0
    assert cli.main(common + ["--engine", "cosim", "--out", str(tmp_path / "cosim")]) == 0
    mono, cosim = _table(tmp_path / "mono"), _table(tmp_path / "cosim")
    assert mono.dtype.names == cosim.dtype.names
    np.testing.assert_array_equal(mono["time"], cosim["time"])
    for constant in ("plant.f[1;1]", "plant.f[2;2]", "controller.Kp[1]"):    # parameters: same values
        np.testing.assert_array_equal(mono[constant], cosim[constant])
    metrics = json.loads((tmp_path / "mono" / "metrics.json").read_text())
    assert metrics["engine"] == "monolithic" and metrics["status"] == COMPLETED and metrics["t_end"] == 0.004
    assert metrics["constants"] == {"plant.deflection_ratio_limit": 0.1}


def test_cosimulation_converges_to_the_monolithic_solution(fmu_dir, tmp_path):
    """Case 1, proposed law, alpha = 0 (joint feedback) over 0.1 s: the Gauss-Seidel co-simulation holds Kp sgn(e)
    and the network torque over each step, an O(h) error. At the default step h = 1e-4 s its angles
    stay within 0.06 rad and its modal coordinates within 0.05 m of the monolithic solution, and
    these differences and that of ||W|| fall as the step falls (about halving with h). (||V|| is
    driven by the chattering of the error and converges less regularly.)"""
    options = dict(stop_time=0.1, output_interval=4e-4)
    mono = run_scenario(make_scenario(1, "proposed", 0.0, engine="monolithic", **options), tmp_path / "mono",
                        fmus=fmu_dir)
    assert mono["status"] == COMPLETED
    reference = _table(tmp_path / "mono")
    angles, modes, weights = [], [], []
    for step in (4e-4, 2e-4, 1e-4):
        out = tmp_path / f"cosim_{step:g}"
        assert run_scenario(make_scenario(1, "proposed", 0.0, step=step, master="gauss-seidel", **options), out,
                            fmus=fmu_dir)["status"] == COMPLETED
        table = _table(out)
        angles.append(_max_difference(table, reference, ("plant.theta[", "plant.y[", "plant.y_tip[")))
        modes.append(_max_difference(table, reference, ("plant.delta[",)))
        weights.append(_max_difference(table, reference, ("controller.W_norm",)))
    for errors in (angles, modes, weights):
        assert errors[0] > 1.5 * errors[1] and errors[1] > 1.5 * errors[2], errors
    assert angles[-1] < 0.06 and modes[-1] < 0.05, (angles, modes)


def test_diverging_arm_is_reported_with_its_time(fmu_dir, tmp_path):
    """Lewis's law with the tip output (case 1, alpha = 1) blows the arm up at t ~ 0.04 s even
    without sample-and-hold: the plant's rule |d_i| / l_i > divergence_ratio ends the run."""
    metrics = run_scenario(make_scenario(1, "lewis", 1.0, engine="monolithic", stop_time=0.1), tmp_path,
                           fmus=fmu_dir)
    assert metrics["status"] == DIVERGED and "divergence_ratio = 1" in metrics["message"]
    assert 0.02 < metrics["t_end"] < 0.06
    table = _table(tmp_path)
    assert table["time"][-1] == metrics["t_end"]
    assert np.all(table["plant.deflection_ratio[1]"] <= 1.0)


def test_lower_divergence_ratio_ends_both_engines_together(fmu_dir, tmp_path):
    """The same parameter, the same rule: with divergence_ratio = 0.05 the bounded case 1 run stops
    where the deflection of link 1 first reaches 5 % of its length, in either engine."""
    ends = {}
    for engine in ("cosim", "monolithic"):
        scenario = make_scenario(1, "proposed", 0.0, engine=engine, stop_time=0.05,
                                 overrides=(("plant.divergence_ratio", "0.05"),))
        metrics = run_scenario(scenario, tmp_path / engine, fmus=fmu_dir)
        assert metrics["status"] == DIVERGED, metrics["message"]
        ends[engine] = metrics["t_end"]
    assert abs(ends["cosim"] - ends["monolithic"]) < 2e-3, ends


def test_scenario_values_reach_the_plain_objects():
    scenario = make_scenario(2, "proposed", 0.5, overrides=(
        ("plant.EI[2]", "1.5"), ("controller.Kp[2]", "120"), ("trajectory.t_switch", "2.5"), ("plant.N[1]", "3")))
    loop = ClosedLoop(configured_slaves(scenario))
    params = loop.model.params
    assert (params.m_p, params.J_p, params.damping, params.EI, params.N) == (0.01, 0.0005, 0.6, (1.0, 1.5), (3, 2))
    assert loop.alpha == 0.5 and loop.n_q == 7
    np.testing.assert_array_equal(loop.law.Kp, [160.0, 120.0])
    assert loop.trajectory.t_switch == 2.5
    with pytest.raises(ConfigurationError, match="rejected"):
        configured_slaves(make_scenario(1, "proposed", overrides=(("plant.N[1]", "9"),)))
    with pytest.raises(ConfigurationError, match="no variable"):
        configured_slaves(make_scenario(1, "proposed", overrides=(("controller.Kq", "1"),)))


def test_sliding_joint_follows_its_trajectory():
    """On a sliding surface the equivalent torque gives d2y_i/dt2 = y_d_ddot_i + 2 omega e_dot_i +
    omega^2 e_i, and it is what the switching term would have to produce (between +-Kp around g)."""
    loop = ClosedLoop(configured_slaves(make_scenario(1, "proposed", 0.0)))
    t, s = 0.5, loop.s0.copy()
    s[1], s[loop.n_q + 1] = 0.877, -0.5          # joint 2 near y_d2 = cos 0.5 = 0.8776
    mode = loop.initial_mode(t, s).with_sliding(1)
    qdd = loop.derivative(t, s, mode)[loop.n_q:loop.n_x]
    e, e_dot, _, _, y_d_ddot = loop.controller_inputs(t, s)
    target = y_d_ddot[1] + 2 * SLIDING_OMEGA * e_dot[1] + SLIDING_OMEGA ** 2 * e[1]
    np.testing.assert_allclose((loop.C @ qdd)[1], target, rtol=1e-9)
    switched = loop.torque(t, s, mode) - loop.torque(t, s, mode.with_sign(1, 0.0))
    assert (abs(switched[1]) <= loop.law.Kp[1]) == (loop.sliding_margins(t, s, mode)[1] >= 0.0)


@pytest.mark.parametrize("controller", ["proposed", "lewis"])
def test_loop_eigenvalue_estimate_is_that_of_the_closed_loop_jacobian(controller):
    """The estimate (arm linearised at rest plus the law's linear part) against the Jacobian of the
    closed loop's arm dynamics at the start, with the start weights and the switching term's sign
    held: the network output and its derivatives vanish with zero weights, the torque's effect
    through M(q) is small."""
    scenario = make_scenario(1, controller, 1.0)
    loop = ClosedLoop(configured_slaves(scenario))
    x0, n_x, step = loop.s0[:loop.n_x], loop.n_x, 1e-7
    mode = loop.initial_mode(0.0, loop.s0)

    def arm(x):
        return loop.derivative(0.0, np.concatenate([x, loop.s0[n_x:]]), mode)[:n_x]
    jacobian = np.column_stack([(arm(x0 + step * d) - arm(x0 - step * d)) / (2 * step) for d in np.eye(n_x)])
    estimate = loop_eigenvalue_estimate(scenario)
    np.testing.assert_allclose(estimate, np.max(np.abs(np.linalg.eigvals(jacobian))), rtol=1e-5)
    assert (2.0 / estimate < 1e-4) == (controller == "lewis")      # is the default step beyond 2 / |lambda|?


def test_sliding_start_does_not_depend_on_the_solver_tolerance(fmu_dir, tmp_path):
    """Case 2 with a payload of 0.025 kg, proposed law, alpha = 0.5: joint 1 relays about e_1 = 0 until
    its half-waves fall below CHATTER_INTERVAL (t ~ 0.65 s), then slides. Next to a slow crossing the
    computed sign of e_1 flips back and forth within the rounding of y_d - y; such flips are not
    half-waves of the chattering, so the engine's tolerance changes the angles by far less than the
    chattering's amplitude (counted as half-waves, they started the sliding 0.07 s early at rtol 1e-6
    and moved the angles by 2e-3 rad)."""
    scenario = make_scenario(2, "proposed", 0.5, engine="monolithic", stop_time=1.0,
                             overrides=(("plant.m_p", "0.025"), ("plant.J_p", "0.00125")))
    tables = []
    for rtol in (monolithic.RTOL, monolithic.RTOL * 1e-2):
        sink = ResultSink(tmp_path / f"rtol{rtol:g}")
        try:
            outcome = monolithic.simulate(scenario, fmu_dir, sink, NoProgress(), StopRequest(), rtol=rtol,
                                          atol=monolithic.ATOL * rtol / monolithic.RTOL)
        finally:
            sink.close()
        assert outcome.status == COMPLETED
        tables.append(_table(tmp_path / f"rtol{rtol:g}"))
    assert _max_difference(*tables, ("plant.theta[", "plant.y_tip[")) < 1e-5


def test_a_sign_flip_within_rounding_is_no_half_wave():
    """`_Run._switch` on a crossing whose half-wave has the amplitude of rounding noise: the sign follows,
    the crossing time and amplitude of the last real half-wave are kept."""
    loop = ClosedLoop(configured_slaves(make_scenario(1, "proposed", 0.0)))
    run = monolithic._Run(loop, None, None, NoProgress(), StopRequest(), [0.0, 1.0], None, 1e-6, 1e-8)
    run.t, run.mode = 0.5, Mode((1.0, 1.0), (False, False))
    run.last_crossing[0], run.peak_error[0] = 0.5 - 1e-15, 1e-16
    run._switch(0)
    assert run.mode.signs == (-1.0, 1.0) and run.last_crossing[0] == 0.5 - 1e-15 and run.peak_error[0] == 1e-16
    run.peak_error[0] = 1e-6                     # a real half-wave, long and large: a crossing, no sliding
    run._switch(0)
    assert run.mode.signs == (1.0, 1.0) and run.last_crossing[0] == 0.5 and run.peak_error[0] == 0.0
