"""Physics of the plain plant model: modes, inertia, Coriolis terms, energy, integrator."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexarm.fmus.plant import native_library
from flexarm.fmus.plant.arm_model import ArmModel, ArmParameters
from flexarm.fmus.plant.integrator import Ros34pw2Integrator, advance
from flexarm.fmus.plant.modes import clamped_mass_modes

PAPER = ArmParameters()


def random_states(model, count, seed, deflection=0.05):
    rng = np.random.default_rng(seed)
    n = model.n_q
    for _ in range(count):
        q = np.concatenate([rng.uniform(-math.pi, math.pi, 2), rng.uniform(-deflection, deflection, n - 2)])
        yield q, rng.normal(size=n)


# ---- modes ---------------------------------------------------------------------------------------

def test_de_luca_siciliano_example_frequencies_and_tip_values():
    """Their example arm (payload 0.1 kg, 0.0005 kg m^2) as tabulated in public implementations."""
    p = ArmParameters(m_p=0.1, J_p=0.0005)
    model = ArmModel(p)
    f1, f2 = model.frequencies_hz
    np.testing.assert_allclose(np.round(f1, 2), [0.48, 1.80])
    np.testing.assert_allclose(np.round(f2, 2), [2.18, 15.91])
    np.testing.assert_allclose(np.round(np.abs(model.modes[0].tip), 3), [0.186, 0.215])
    np.testing.assert_allclose(np.round(np.abs(model.modes[1].tip), 3), [0.883, 0.069])


@pytest.mark.parametrize("M_L, J_L", [(0.0, 0.0), (1.2, 0.13), (0.01, 0.0005)])
def test_mode_shapes_satisfy_boundary_conditions_and_normalisation(M_L, J_L):
    rho, length, EI = 0.2, 0.5, 1.0
    md = clamped_mass_modes(4, length, rho, EI, M_L, J_L)
    for j, (omega, beta, coef) in enumerate(zip(md.omega, md.beta, md.coefficients)):
        phi = lambda k: md.shape([0.0, length], k)[j]  # noqa: E731
        # size of the terms that cancel in each condition: beta^k |A, B| cosh(beta l)
        size = lambda k: beta ** k * np.abs(coef).sum() * math.cosh(beta * length)  # noqa: E731
        assert abs(phi(0)[0]) < 1e-12 * size(0) and abs(phi(1)[0]) < 1e-12 * size(1)   # clamped at the hub
        assert abs(EI * phi(2)[1] - J_L * omega ** 2 * phi(1)[1]) < 1e-10 * EI * size(2)  # tip moment
        assert abs(EI * phi(3)[1] + M_L * omega ** 2 * phi(0)[1]) < 1e-10 * EI * size(3)  # tip shear
    gm = md.Phi + M_L * np.outer(md.tip, md.tip) + J_L * np.outer(md.tip_slope, md.tip_slope)
    np.testing.assert_allclose(gm, rho * length * np.eye(4), atol=1e-10)


def test_clamped_free_roots_without_tip_load():
    md = clamped_mass_modes(3, 0.5, 0.2, 1.0)
    np.testing.assert_allclose(md.beta * 0.5, [1.8751040687, 4.6940911330, 7.8547574382], rtol=1e-9)


def test_payload_and_heavier_hub_lower_the_frequencies():
    base = ArmModel(PAPER).frequencies_hz
    for changed in (ArmModel(ArmParameters(m_p=0.05, J_p=0.001)), ArmModel(ArmParameters(m_h=(1.0, 2.0)))):
        assert np.all(changed.frequencies_hz[0] < base[0])
    assert np.all(ArmModel(ArmParameters(m_p=0.05, J_p=0.001)).frequencies_hz[1] < base[1])


# ---- inertia and Coriolis terms ----------------------------------------------------------------

@pytest.mark.parametrize("N", [(1, 1), (2, 2), (3, 1), (4, 4)])
def test_mass_matrix_symmetric_positive_definite(N):
    model = ArmModel(ArmParameters(N=N, m_p=0.01, J_p=0.0005))
    for deflection in (0.05, 0.3):
        for q, _ in random_states(model, 50, seed=1, deflection=deflection):
            M = model.mass_matrix(q)
            np.testing.assert_array_equal(M, M.T)
            assert np.linalg.eigvalsh(M)[0] > 0


@pytest.mark.parametrize("N", [(2, 2), (1, 3)])
def test_mdot_minus_2c_is_skew_symmetric(N):
    model = ArmModel(ArmParameters(N=N, m_p=0.01, J_p=0.0005))
    eps = 1e-6
    for q, qd in random_states(model, 20, seed=2):
        Mdot = (model.mass_matrix(q + eps * qd) - model.mass_matrix(q - eps * qd)) / (2 * eps)
        S = Mdot - 2 * model.coriolis_matrix(q, qd)
        assert np.max(np.abs(S + S.T)) < 1e-7 * max(1.0, np.max(np.abs(Mdot)))
        _, h = model.mass_and_bias(q, qd)
        np.testing.assert_allclose(h, model.coriolis_matrix(q, qd) @ qd, rtol=1e-10, atol=1e-12)


def _zero_deflection_mass_matrix(model, theta2):
    """M(theta, 0) of De Luca and Siciliano's model, assembled from the kinetic energy at zero deflection.

    2T = J_h1 w1^2 + [J_o1 w1^2 + 2 w1 psi1.d1' + d1'Phi1 d1'] + (m_h2 + m2 + m_p) a^2 + (J_h2 + J_o2) w2^2
       + J_s2 (w1 + s1')^2 + 2 a cos(theta2) (mc2 w2 + sigma2.d2') + 2 w2 psi2.d2' + d2'Phi2 d2'
       + m_p [2 a cos(theta2) g + g^2] + J_p (w2 + s2')^2,
    a = l1 w1 + tip1.d1', w2 = w1 + slope1.d1' + w2_joint, g = l2 w2 + tip2.d2'.
    """
    p, (m1, m2) = model.params, model.modes
    n1, n2 = model.n_modes
    n = model.n_q
    e1 = np.eye(n)[0]
    d1 = lambda v: np.concatenate([[0, 0], v, np.zeros(n2)])  # noqa: E731
    d2 = lambda v: np.concatenate([[0, 0], np.zeros(n1), v])  # noqa: E731
    a = p.l[0] * e1 + d1(m1.tip)
    s1 = d1(m1.tip_slope)
    w2 = e1 + s1 + np.eye(n)[1]
    g = p.l[1] * w2 + d2(m2.tip)
    s2 = d2(m2.tip_slope)
    sym = lambda u, v: np.outer(u, v) + np.outer(v, u)  # noqa: E731
    M = (p.J_h[0] + p.J_o[0]) * np.outer(e1, e1) + sym(e1, d1(m1.psi))
    M[2:2 + n1, 2:2 + n1] += m1.Phi
    M += (p.m_h[1] + p.m[1] + p.m_p) * np.outer(a, a) + (p.J_h[1] + p.J_o[1]) * np.outer(w2, w2)
    M += p.J_s2 * np.outer(e1 + s1, e1 + s1)
    M += math.cos(theta2) * sym(a, p.m[1] * p.l[1] / 2 * w2 + d2(m2.sigma)) + sym(w2, d2(m2.psi))
    M[2 + n1:, 2 + n1:] += m2.Phi
    M += p.m_p * (math.cos(theta2) * sym(a, g) + np.outer(g, g)) + p.J_p * np.outer(w2 + s2, w2 + s2)
    return M


@pytest.mark.parametrize("params", [PAPER, ArmParameters(m_p=0.01, J_p=0.0005, J_s2=0.02, N=(3, 2))])
def test_mass_matrix_at_zero_deflection_matches_de_luca_siciliano(params):
    model = ArmModel(params)
    for theta2 in np.linspace(-3, 3, 7):
        q = np.zeros(model.n_q)
        q[1] = theta2
        np.testing.assert_allclose(model.mass_matrix(q), _zero_deflection_mass_matrix(model, theta2),
                                   rtol=1e-12, atol=1e-14)


# ---- energy ----------------------------------------------------------------------------------------

def _simulate(model, x0, duration, tau=(0.0, 0.0), samples=201):
    tau = np.asarray(tau, float)
    t_eval = np.linspace(0, duration, samples)
    sol = solve_ivp(lambda t, x: model.derivative(x, tau), (0, duration), x0, method="DOP853",
                    rtol=1e-10, atol=1e-12, t_eval=t_eval)
    assert sol.success
    return sol


def test_energy_conserved_without_damping_and_torque():
    model = ArmModel(ArmParameters(damping=0.0))
    delta0 = np.zeros((2, 4))
    delta0[0, 0], delta0[1, 0] = 0.01, -0.005
    x0 = model.initial_state(theta_dot=(0.5, -0.3), delta=delta0)
    sol = _simulate(model, x0, 10.0)
    energy = np.array([model.energy(x) for x in sol.y.T])
    assert np.max(np.abs(energy - energy[0])) < 1e-7 * energy[0]


def test_energy_dissipated_monotonically_with_damping():
    model = ArmModel(ArmParameters(damping=0.2))
    delta0 = np.zeros((2, 4))
    delta0[0, 0], delta0[1, 1] = 0.01, 0.002
    sol = _simulate(model, model.initial_state(delta=delta0), 3.0)
    energy = np.array([model.energy(x) for x in sol.y.T])
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert energy[-1] < 0.5 * energy[0]


# ---- integrator ------------------------------------------------------------------------------------

@pytest.mark.parametrize("damping", [0.2, 0.6])
def test_integrator_matches_reference_and_ignores_communication_step(damping):
    model = ArmModel(ArmParameters(damping=damping, m_p=0.01, J_p=0.0005))
    tau = np.array([0.5, -0.2])
    x0 = model.initial_state()
    reference = solve_ivp(lambda t, x: model.derivative(x, tau), (0, 1.0), x0, method="Radau",
                          rtol=1e-10, atol=1e-12).y[:, -1]
    finals = []
    for H in (1e-3, 1e-2):
        integrator = Ros34pw2Integrator(model)
        x = x0
        for _ in range(int(round(1.0 / H))):
            x = integrator.advance(x, tau, H)
        finals.append(x)
        np.testing.assert_allclose(x, reference, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(finals[0], finals[1], rtol=1e-4, atol=1e-6)


# ---- the C library and its Python twins --------------------------------------------------------------

@pytest.mark.skipif(native_library.library() is None, reason="no C compiler: only the Python twins exist")
@pytest.mark.parametrize("N", [(1, 4), (2, 2), (4, 3)])
def test_c_library_matches_its_python_twins(N):
    model = ArmModel(ArmParameters(N=N, damping=0.4, m_p=0.01, J_p=0.0005))
    n = model.n_q
    for q, qd in random_states(model, 5, seed=3):
        M, h = model.mass_and_bias(q, qd)                      # C
        M_py, h_py = np.empty((n, n)), np.empty(n)
        model.terms(q, qd, model.terms_parameters, M_py, h_py)  # Python
        np.testing.assert_allclose(M, M_py, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(h, h_py, rtol=1e-12, atol=1e-14)
    integrator = Ros34pw2Integrator(model)
    x_c = integrator.advance(model.initial_state(theta_dot=(1.0, -0.5)), (2.0, -1.0), 0.02)
    x_py = model.initial_state(theta_dot=(1.0, -0.5))
    control = np.array([1e-4, 1e-12, 0.0, 0.0])
    status = advance(x_py, np.array([2.0, -1.0]), 0.02, control, 1e-4, 1e-7, np.diag(model.K).copy(),
                     np.diag(model.D).copy(), model.terms_parameters, model.terms)
    assert status == 0
    np.testing.assert_allclose(x_c, x_py, rtol=1e-10, atol=1e-13)
    assert integrator.steps == control[2]
