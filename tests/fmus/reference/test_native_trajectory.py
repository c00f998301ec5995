"""The trajectory's C twin (native/trajectory.c) against the plain-Python trajectory, and the TipTrajectory
slave's outputs in C (as the FMU's loader computes them) against its Python twin."""

import math

import numpy as np
import pytest

from flexarm.fmus.reference import native_library
from flexarm.fmus.reference import slave as trajectory_slave
from flexarm.fmus.reference.trajectory import PAPER_T_SWITCH, QUINTIC, SINUSOID, STEP, Trajectory

pytestmark = pytest.mark.skipif(native_library.library() is None,
                                reason="no C compiler: only the Python twin exists")

TRAJECTORIES = {
    "paper": Trajectory(),
    "step": Trajectory(STEP, t_switch=0.5, amplitude=(0.3, -0.2)),
    "sinusoid": Trajectory(SINUSOID, t_switch=3.0, amplitude=(0.5, 2.0), frequency=(0.2, 1.5), phase=(0.1, -1.0)),
    "quintic": Trajectory(QUINTIC, t_switch=2.0, amplitude=(0.8, -0.4)),
}


def _times(trajectory):
    """Times before the start, across the motion, at and just around t_switch, and after it."""
    T = trajectory.t_switch
    return np.concatenate((np.linspace(-1.0, T + 2.0, 2001), [0.0, T, np.nextafter(T, 0.0), np.nextafter(T, 9.0)]))


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_c_and_python_give_the_same_trajectory(name):
    """One time at a time in C, one time and all times at once in numpy: the same numbers (the sines
    of numpy and of the C library may differ in the last bit on other machines, the rest is exact)."""
    trajectory = TRAJECTORIES[name]
    times = _times(trajectory)
    together = np.concatenate(trajectory.evaluate(times))
    c = np.column_stack([np.concatenate(native_library.evaluate(trajectory, t)) for t in times])
    one = np.column_stack([np.concatenate(trajectory.evaluate(t)) for t in times])
    np.testing.assert_array_equal(one, together)
    if trajectory.profile in (STEP, QUINTIC):
        np.testing.assert_array_equal(c, one)
    else:
        np.testing.assert_array_max_ulp(c, one, maxulp=1)
    assert np.ptp(one[0]) > 0.1                                 # the trajectory does move


T0, H = 0.3, 0.12


def _slave_run(monkeypatch, native, start_values):
    """Outputs of a TipTrajectory slave (used directly, not in an FMU) over 40 steps from T0 = 0.3 s
    at communication points T0 + k H, which often differ in the last bit from the previous point plus H
    (the slave's time after a step, which its outputs are evaluated at); and whether the outputs
    after a rollback to the state of step 20 repeat those of step 20 on."""
    if not native:
        monkeypatch.setattr(native_library, "library", lambda: None)
    trajectory = trajectory_slave.TipTrajectory(instance_name="trajectory", resources=None)
    vr = {spec.name: k for k, spec in enumerate(trajectory.scalar_variables)}
    trajectory.setup_experiment(T0)
    trajectory.enter_initialization_mode()
    for name, value in start_values.items():
        (trajectory.set_integer if name == "profile" else trajectory.set_real)([vr[name]], [value])
    outputs = [vr[f"{base}[{i}]"] for base in ("y_d", "y_d_dot", "y_d_ddot") for i in (1, 2)]
    rows = [trajectory.get_real(outputs)]
    trajectory.exit_initialization_mode()
    assert (trajectory.native is not None) == native
    for k in range(40):
        if k == 20:
            state = trajectory._get_fmu_state()
        assert trajectory.do_step(T0 + k * H, H)
        rows.append(trajectory.get_real(outputs))
    trajectory._set_fmu_state(state)
    again = []
    for k in range(20, 40):
        assert trajectory.do_step(T0 + k * H, H)
        again.append(trajectory.get_real(outputs))
    return np.array(rows), again == rows[21:], trajectory.time


@pytest.mark.parametrize("start_values", [{}, {"profile": QUINTIC, "t_switch": 2.0, "amplitude[1]": 0.8},
                                          {"profile": STEP, "t_switch": 1.0}], ids=["paper", "quintic", "step"])
def test_trajectory_slave_outputs_in_c_as_its_python_twin(monkeypatch, start_values):
    """The slave's outputs in C (trajectory_step.c, computed when read at the slave's time) and, without
    the library, in Python at every step: the same trajectory at the same times, and a rolled-back run
    repeats exactly."""
    c_rows, c_repeats, c_time = _slave_run(monkeypatch, True, start_values)
    python_rows, python_repeats, python_time = _slave_run(monkeypatch, False, start_values)
    assert c_repeats and python_repeats and c_time == python_time
    np.testing.assert_array_max_ulp(c_rows, python_rows, maxulp=1)
    kwargs = {name: value for name, value in start_values.items() if "[" not in name}
    trajectory = Trajectory(**kwargs, amplitude=(start_values.get("amplitude[1]", 1.0), 1.0))
    times = [T0] + [T0 + k * H + H for k in range(40)]            # the host's t + h, as fmi2DoStep ends
    assert sum(t != T0 + (k + 1) * H for k, t in enumerate(times[1:])) > 5
    expected = np.column_stack([np.concatenate(trajectory.evaluate(t)) for t in times]).T
    np.testing.assert_array_max_ulp(python_rows, expected, maxulp=1)
    assert math.isclose(c_time, T0 + 40 * H) and PAPER_T_SWITCH < T0 + 40 * H      # past every t_switch
