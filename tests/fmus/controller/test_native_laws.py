"""The controllers' C library against its plain-Python twins (laws, integrator)."""

import numpy as np
import pytest

from flexarm.fmus.controller import native_library
from flexarm.fmus.controller import slave as controller_slave
from flexarm.fmus.controller.integrator import integrate_weights
from flexarm.fmus.controller.laws import LewisLaw, ProposedLaw

pytestmark = pytest.mark.skipif(native_library.library() is None,
                                reason="no C compiler: only the Python twins exist")

LAWS = {
    "proposed": ProposedLaw(),
    "proposed, boundary layer and limit": ProposedLaw(Kp=(150.0, 90.0), E=70.0, Q=120.0, h=3, phi=0.05,
                                                      tau_max=40.0),
    "lewis": LewisLaw(),
    "lewis, other gains and limit": LewisLaw(Kv=(8.0, 12.0), Lambda=(6.0, 11.0), F=500.0, G=900.0, kappa=0.5,
                                             Kz=0.2, Zm=300.0, h=7, tau_max=60.0),
}


def relative_difference(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1.0, np.max(np.abs(b))))


def random_inputs(rng, scale=1.0):
    return tuple(scale * rng.normal(size=2) for _ in range(5))


@pytest.mark.parametrize("name", sorted(LAWS))
def test_torque_derivative_and_rate_bound_agree(name):
    law = LAWS[name]
    compiled = native_library.compiled(law)
    rng = np.random.default_rng(11)
    clipped = 0
    for _ in range(300):
        z = rng.normal(scale=rng.choice([0.05, 0.7, 3.0]), size=law.n_states)
        inputs = random_inputs(rng, rng.choice([0.01, 1.0, 10.0]))
        tau, dz = law.torque_and_derivative(z, *inputs)
        tau_c, dz_c = compiled.torque_and_derivative(z, *inputs)
        assert relative_difference(tau_c, tau) <= 1e-12
        assert relative_difference(dz_c, dz) <= 1e-12
        np.testing.assert_array_equal(compiled.torque(z, *inputs), tau_c)
        # the bound's d = s (1 - s) cancels for saturated neurons (s near 1), where it magnifies the ulp by
        # which numpy's tanh and the C library's may differ (1e-16 / (1 - s) relative); a bound of 1e-6 1/s
        # or less is zero for the substep rule (which caps substeps at max_substep, 1e-3 s)
        assert compiled.rate_bound(z, *inputs) == pytest.approx(law.rate_bound(z, *inputs), rel=1e-10, abs=1e-6)
        clipped += law.tau_max > 0.0 and bool(np.any(np.abs(tau) == law.tau_max))
    assert law.tau_max == 0.0 or clipped > 10       # the limit was exercised


def test_switching_term_and_its_zero():
    law = ProposedLaw()
    compiled = native_library.compiled(law)
    z, zero = np.zeros(law.n_states), np.zeros(2)
    e = np.array([0.0, -0.02])
    np.testing.assert_array_equal(compiled.torque(z, e, zero, zero, zero, zero), [0.0, -160.0])   # sgn(0) = 0
    for phi in (0.0, 0.05):                          # a NaN error gives a NaN torque, as in Python
        e = np.array([np.nan, 0.1])
        law = ProposedLaw(phi=phi)
        assert np.isnan(law.torque(z, e, zero, zero, zero, zero)).all()
        assert np.isnan(native_library.compiled(law).torque(z, e, zero, zero, zero, zero)).all()


@pytest.mark.parametrize("name", sorted(LAWS))
def test_controller_steps_agree(name):
    """A run of communication steps from the paper's start (zero weights, the fastest learning for Lewis's
    law: thousands of substeps) and from random weights, inputs held over each step."""
    law = LAWS[name]
    compiled = native_library.compiled(law)
    rng = np.random.default_rng(12)
    start_inputs = (np.array([0.0, 1.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]),
                    np.array([0.0, -1.0]))
    for z, step, max_substep in ((law.initial_state(), 1e-3, 1e-3),
                                 (rng.normal(scale=0.5, size=law.n_states), 5e-3, 4e-4)):
        for k in range(20):
            inputs = start_inputs if k == 0 else random_inputs(rng, 0.3)
            z_py = integrate_weights(law, z, step, inputs, max_substep)
            z_c = compiled.integrate(z, step, inputs, max_substep)
            assert z_py is not None and relative_difference(z_c, z_py) <= 1e-12
            z = z_py
        assert np.max(np.abs(z)) > 0.01       # the weights moved


def test_diverging_weights_are_reported_by_both():
    law = ProposedLaw(E=1e300, Q=1e300)
    inputs = tuple(np.ones(2) for _ in range(5))
    assert integrate_weights(law, law.initial_state(), 1e-3, inputs) is None
    assert native_library.compiled(law).integrate(law.initial_state(), 1e-3, inputs) is None
    nan_inputs = (np.array([np.nan, 0.0]),) + inputs[1:]
    assert native_library.compiled(ProposedLaw()).integrate(law.initial_state(), 1e-3, nan_inputs) is None


def _slave_run(model, monkeypatch, native):
    """Outputs of a controller slave (used directly, not in an FMU) over 20 steps with changing inputs,
    read before and after each step; and whether a step repeated after a state rollback is the same."""
    if not native:
        monkeypatch.setattr(native_library, "library", lambda: None)
    controller = getattr(controller_slave, model)(instance_name="controller", resources=None)
    controller.setup_experiment(0.0)
    controller.enter_initialization_mode()
    controller.exit_initialization_mode()
    assert (controller.native is not None) == native
    vr = {spec.name: k for k, spec in enumerate(controller.scalar_variables)}
    inputs = [vr[f"{base}[{i}]"] for base in ("y", "y_dot", "y_d", "y_d_dot", "y_d_ddot") for i in (1, 2)]
    outputs = [vr[name] for name in ("tau[1]", "tau[2]", "e[1]", "e[2]", "W_norm", "V_norm")]
    rows = []
    for k in range(20):
        controller.set_real(inputs, [0.01 * (k + 1) * (-1) ** i + 0.02 * i for i in range(10)])
        rows.append(controller.get_real(outputs))
        assert controller.do_step(k * 1e-3, 1e-3)
        rows.append(controller.get_real(outputs))
    state = controller._get_fmu_state()
    ahead = [controller.do_step(0.02, 1e-3), controller.get_real(outputs)]
    controller._set_fmu_state(state)
    return np.array(rows), ahead == [controller.do_step(0.02, 1e-3), controller.get_real(outputs)]


@pytest.mark.parametrize("model", ["NNTipController", "LewisNNController"])
def test_controller_slave_steps_in_c_as_its_python_twin(model, monkeypatch):
    """The slave's step and torque in C (controller_step.c, as the FMU's loader calls them) and, without
    the library, in the Python twins: equal to round-off, and a rolled-back step repeats exactly."""
    c_rows, c_repeats = _slave_run(model, monkeypatch, native=True)
    python_rows, python_repeats = _slave_run(model, monkeypatch, native=False)
    assert c_repeats and python_repeats
    assert relative_difference(c_rows, python_rows) < 1e-12
    assert np.ptp(c_rows[:, 4]) > 0.0          # the weights did move
