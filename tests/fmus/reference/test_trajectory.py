"""Desired tip trajectories: the paper's profile of section 5 and the other selectable profiles,
as a plain module and as the TipTrajectory FMU."""

import math

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy_host import FmpyInstance, status_of

from flexarm.fmus.reference.trajectory import PAPER, PAPER_T_SWITCH, QUINTIC, SINUSOID, STEP, Trajectory


def test_paper_profile_is_sin_cos_then_held():
    traj = Trajectory()
    t = np.array([0.0, 0.7, 2.0, 4.0, PAPER_T_SWITCH - 1e-9, PAPER_T_SWITCH, 5.0, 20.0])
    y, dy, ddy = traj.evaluate(t)
    before = t < 3.0 * math.pi / 2.0
    tb = t[before]
    np.testing.assert_allclose(y[:, before], [np.sin(tb), np.cos(tb)], atol=1e-14)
    np.testing.assert_allclose(dy[:, before], [np.cos(tb), -np.sin(tb)], atol=1e-14)
    np.testing.assert_allclose(ddy[:, before], [-np.sin(tb), -np.cos(tb)], atol=1e-14)
    after = ~before
    held = np.array([[math.sin(3 * math.pi / 2)], [math.cos(3 * math.pi / 2)]])
    np.testing.assert_allclose(y[:, after], np.broadcast_to(held, (2, after.sum())), atol=1e-14)
    assert np.all(dy[:, after] == 0.0) and np.all(ddy[:, after] == 0.0)


def test_scalar_time_gives_joint_vectors():
    y, dy, ddy = Trajectory().evaluate(1.0)
    assert y.shape == dy.shape == ddy.shape == (2,)
    np.testing.assert_allclose(y, [math.sin(1.0), math.cos(1.0)], atol=1e-15)


def test_step_profile():
    traj = Trajectory(STEP, t_switch=0.5, amplitude=(0.3, -0.2))
    y, dy, ddy = traj.evaluate(np.array([0.0, 0.49, 0.5, 3.0]))
    np.testing.assert_array_equal(y, [[0.0, 0.0, 0.3, 0.3], [0.0, 0.0, -0.2, -0.2]])
    assert not dy.any() and not ddy.any()


def test_sinusoid_profile_and_its_paper_special_case():
    traj = Trajectory(SINUSOID, t_switch=30.0, amplitude=(0.5, 2.0), frequency=(0.2, 1.5), phase=(0.1, -1.0))
    t = np.linspace(0.0, 10.0, 41)
    y, dy, ddy = traj.evaluate(t)
    w = 2 * math.pi * np.array([0.2, 1.5])[:, None]
    arg = w * t + np.array([0.1, -1.0])[:, None]
    amp = np.array([0.5, 2.0])[:, None]
    np.testing.assert_allclose(y, amp * np.sin(arg), atol=1e-13)
    np.testing.assert_allclose(dy, amp * w * np.cos(arg), atol=1e-12)
    np.testing.assert_allclose(ddy, -amp * w ** 2 * np.sin(arg), atol=1e-11)
    t = np.linspace(0.0, 8.0, 17)
    for a, b in zip(Trajectory(SINUSOID).evaluate(t), Trajectory(PAPER).evaluate(t)):
        np.testing.assert_allclose(a, b, atol=1e-14)


def test_quintic_profile_is_rest_to_rest():
    T, amp = 2.0, np.array([0.8, -0.4])
    traj = Trajectory(QUINTIC, t_switch=T, amplitude=amp)
    y, dy, ddy = traj.evaluate(np.array([-1.0, 0.0, T, T + 1.0]))
    np.testing.assert_allclose(y, np.column_stack([0 * amp, 0 * amp, amp, amp]), atol=1e-15)
    np.testing.assert_allclose(dy, 0.0, atol=1e-15)
    np.testing.assert_allclose(ddy, 0.0, atol=1e-15)
    y_mid, _, ddy_mid = traj.evaluate(T / 2)
    np.testing.assert_allclose(y_mid, amp / 2, atol=1e-15)   # symmetric profile
    np.testing.assert_allclose(ddy_mid, 0.0, atol=1e-14)


@pytest.mark.parametrize("traj", [Trajectory(), Trajectory(QUINTIC, t_switch=3.0, amplitude=(1.0, -2.0)),
                                  Trajectory(SINUSOID, amplitude=(0.4, 0.6), frequency=(0.3, 0.1))],
                         ids=["paper", "quintic", "sinusoid"])
def test_derivatives_are_consistent(traj):
    """y_d_dot and y_d_ddot are the time derivatives of y_d (central differences, away from t_switch)."""
    t = np.concatenate((np.linspace(0.05, traj.t_switch - 0.05, 30), np.linspace(traj.t_switch + 0.05, 10.0, 5)))
    step = 1e-5
    y_p, dy_p, _ = traj.evaluate(t + step)
    y_m, dy_m, _ = traj.evaluate(t - step)
    _, dy, ddy = traj.evaluate(t)
    np.testing.assert_allclose((y_p - y_m) / (2 * step), dy, atol=1e-8)
    np.testing.assert_allclose((dy_p - dy_m) / (2 * step), ddy, atol=1e-7)


@pytest.mark.parametrize("kwargs", [dict(profile=4), dict(t_switch=0.0), dict(t_switch=float("nan"))])
def test_invalid_trajectory_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError):
        Trajectory(**kwargs)


OUTPUTS = [f"{name}[{i}]" for name in ("y_d", "y_d_dot", "y_d_ddot") for i in (1, 2)]


def fmu_outputs(result):
    return [np.array([result[f"{name}[1]"], result[f"{name}[2]"]]) for name in ("y_d", "y_d_dot", "y_d_ddot")]


def test_trajectory_fmu_follows_the_paper_profile(fmu_dir):
    result = simulate_fmu(str(fmu_dir["TipTrajectory"]), start_time=0.0, stop_time=8.0, output_interval=0.01,
                          output=OUTPUTS)
    t = result["time"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(8.0)
    y, dy, ddy = fmu_outputs(result)
    before, after = t < 3 * math.pi / 2, t >= 3 * math.pi / 2
    assert before.sum() > 400 and after.sum() > 300
    np.testing.assert_allclose(y[:, before], [np.sin(t[before]), np.cos(t[before])], atol=1e-12)
    np.testing.assert_allclose(dy[:, before], [np.cos(t[before]), -np.sin(t[before])], atol=1e-12)
    np.testing.assert_allclose(ddy[:, before], [-np.sin(t[before]), -np.cos(t[before])], atol=1e-12)
    np.testing.assert_allclose(y[0, after], -1.0, atol=1e-12)
    np.testing.assert_allclose(y[1, after], 0.0, atol=1e-12)
    assert not dy[:, after].any() and not ddy[:, after].any()


@pytest.mark.parametrize("start_values", [
    {"profile": QUINTIC, "t_switch": 1.5, "amplitude[1]": 0.4, "amplitude[2]": -0.7},
    {"profile": STEP, "t_switch": 0.75, "amplitude[1]": 0.2, "amplitude[2]": 0.1},
    {"profile": SINUSOID, "t_switch": 2.0, "amplitude[1]": 0.3, "frequency[1]": 0.8, "phase[2]": 1.0},
], ids=["quintic", "step", "sinusoid"])
def test_trajectory_fmu_profiles_match_the_plain_module(fmu_dir, start_values):
    result = simulate_fmu(str(fmu_dir["TipTrajectory"]), start_time=0.5, stop_time=3.0, output_interval=0.05,
                          start_values=start_values, output=OUTPUTS)
    assert result["time"][0] == 0.5            # outputs computed at the start time too
    kwargs = dict(profile=start_values["profile"], t_switch=start_values["t_switch"])
    for name in ("amplitude", "frequency", "phase"):       # the FMU's defaults are the paper's values
        default = getattr(Trajectory(), name)
        kwargs[name] = [start_values.get(f"{name}[{i}]", default[i - 1]) for i in (1, 2)]
    expected = Trajectory(**kwargs).evaluate(result["time"])
    for got, want in zip(fmu_outputs(result), expected):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)


@pytest.mark.parametrize("setter, name, value", [("setInteger", "profile", 4), ("setReal", "t_switch", 0.0),
                                                 ("setReal", "frequency[2]", -1.0),
                                                 ("setReal", "amplitude[1]", math.nan)])
def test_trajectory_fmu_rejects_bad_parameters(fmu_dir, tmp_path, setter, name, value):
    instance = FmpyInstance(fmu_dir["TipTrajectory"], tmp_path)
    assert status_of(getattr(instance.slave, setter), [instance.vr(name)], [value]) == 3     # fmi2Error
    errors = [message for status, _, message in instance.messages if status == 3]
    assert errors and name in errors[-1]
    instance.close()
