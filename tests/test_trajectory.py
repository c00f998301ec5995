"""Desired tip trajectories: the paper's profile of section 5 and the other selectable profiles."""

import math

import numpy as np
import pytest

from fmus.reference.trajectory import PAPER, PAPER_T_SWITCH, QUINTIC, SINUSOID, STEP, Trajectory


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
