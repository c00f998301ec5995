"""The NN controllers' torques and tuning laws against the paper's equations (plain modules)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexarm.fmus.controller.integrator import integrate_weights
from flexarm.fmus.controller.laws import LewisLaw, ProposedLaw
from flexarm.fmus.controller.nn import WeightLayout, network_output, nn_input, sigma_hat, sigma_hat_prime, sigmoid


def random_case(rng, h, scale=0.7):
    """Random weights (W, V) and inputs (e, e_dot, y_d, y_d_dot, y_d_ddot)."""
    W = rng.normal(scale=scale, size=(h + 1, 2))
    V = rng.normal(scale=scale, size=(11, h))
    inputs = tuple(rng.normal(size=2) for _ in range(5))
    return W, V, inputs


def explicit_network(W, V, inputs):
    """x, sigma_hat, sigma_hat' and V^T x as nested lists, computed with index loops."""
    e, e_dot, y_d, y_d_dot, y_d_ddot = inputs
    x = [1.0] + [float(v[i]) for v in (e, e_dot, y_d, y_d_dot, y_d_ddot) for i in range(2)]
    h = V.shape[1]
    vtx = [sum(V[l, j] * x[l] for l in range(11)) for j in range(h)]
    s = [1.0 / (1.0 + math.exp(-vtx[j])) for j in range(h)]
    sh = [1.0] + s
    shp = [[0.0] * h for _ in range(h + 1)]
    for j in range(h):
        shp[j + 1][j] = s[j] * (1.0 - s[j])
    return x, sh, shp, vtx


def explicit_laws(W, V, inputs, signal, gamma_w, gamma_v, leak):
    """W_dot = Gw (sh signal^T - sh' V^T x signal^T) - leak Gw W,
    V_dot = Gv x (sh'^T W signal)^T - leak Gv V, entry by entry."""
    x, sh, shp, vtx = explicit_network(W, V, inputs)
    h = V.shape[1]
    W_dot = np.zeros_like(W)
    for i in range(h + 1):
        shp_vtx = sum(shp[i][j] * vtx[j] for j in range(h))
        for k in range(2):
            W_dot[i, k] = gamma_w * (sh[i] * signal[k] - shp_vtx * signal[k]) - leak * gamma_w * W[i, k]
    V_dot = np.zeros_like(V)
    for l in range(11):
        for j in range(h):
            shpT_W_s = sum(shp[i][j] * W[i, k] * signal[k] for i in range(h + 1) for k in range(2))
            V_dot[l, j] = gamma_v * x[l] * shpT_W_s - leak * gamma_v * V[l, j]
    nn_out = [sum(W[i, k] * sh[i] for i in range(h + 1)) for k in range(2)]
    return W_dot, V_dot, nn_out


@pytest.mark.parametrize("h", [1, 5])
def test_proposed_law_matches_eq_8_to_10(h):
    rng = np.random.default_rng(10 + h)
    law = ProposedLaw(Kp=(160.0, 120.0), E=90.0, Q=45.0, h=h)
    for _ in range(5):
        W, V, inputs = random_case(rng, h)
        e = inputs[0]
        z = law.layout.pack(W, V)
        W_dot, V_dot, nn_out = explicit_laws(W, V, inputs, e, 90.0, 45.0, 0.0)
        tau = [nn_out[k] + (160.0, 120.0)[k] * (1.0 if e[k] > 0 else -1.0) for k in range(2)]
        tau_m, dz_m = law.torque_and_derivative(z, *inputs)
        W_dot_m, V_dot_m = law.layout.unpack(dz_m)
        np.testing.assert_allclose(W_dot_m, W_dot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(V_dot_m, V_dot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tau_m, tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(law.torque(z, *inputs), tau_m, rtol=0, atol=0)
        np.testing.assert_allclose(law.derivative(z, *inputs), dz_m, rtol=0, atol=0)


@pytest.mark.parametrize("h", [2, 5])
def test_lewis_law_matches_eq_11_and_its_tuning(h):
    rng = np.random.default_rng(20 + h)
    Kv, Lam, F, G, kappa, Kz, Zm = (10.0, 7.0), (10.0, 4.0), 1000.0, 300.0, 1.5, 0.1, 1000.0
    law = LewisLaw(Kv=Kv, Lambda=Lam, F=F, G=G, kappa=kappa, Kz=Kz, Zm=Zm, h=h)
    for _ in range(5):
        W, V, inputs = random_case(rng, h)
        e, e_dot = inputs[0], inputs[1]
        r = [e_dot[k] + Lam[k] * e[k] for k in range(2)]
        norm_r = math.sqrt(r[0] ** 2 + r[1] ** 2)
        norm_Z = math.sqrt(sum(w ** 2 for w in W.flat) + sum(v ** 2 for v in V.flat))
        z = law.layout.pack(W, V)
        W_dot, V_dot, nn_out = explicit_laws(W, V, inputs, r, F, G, kappa * norm_r)
        v_robust = [-Kz * (norm_Z + Zm) * r[k] for k in range(2)]
        tau = [nn_out[k] + Kv[k] * r[k] - v_robust[k] for k in range(2)]
        tau_m, dz_m = law.torque_and_derivative(z, *inputs)
        W_dot_m, V_dot_m = law.layout.unpack(dz_m)
        np.testing.assert_allclose(W_dot_m, W_dot, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(V_dot_m, V_dot, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(tau_m, tau, rtol=1e-12, atol=1e-12)


def test_lyapunov_identity_of_theorem_1():
    """tr(Wt^T (E^-1 Wt_dot - sh' V^T x e^T + sh e^T)) + tr(Vt^T (Q^-1 Vt_dot + x e^T W^T sh')) = 0
    with Wt = W* - W_hat, Vt = V* - V_hat for constant ideal weights W*, V* (proof of Theorem 1)."""
    rng = np.random.default_rng(3)
    h, E, Q = 5, 90.0, 37.0
    law = ProposedLaw(E=E, Q=Q, h=h)
    for _ in range(20):
        W_hat, V_hat, inputs = random_case(rng, h)
        W_star, V_star, _ = random_case(rng, h, scale=2.0)
        e = inputs[0][:, None]
        x = nn_input(*inputs)[:, None]
        s = sigmoid(V_hat.T @ x[:, 0])
        sh, shp = sigma_hat(s)[:, None], sigma_hat_prime(s)
        W_hat_dot, V_hat_dot = law.layout.unpack(law.derivative(law.layout.pack(W_hat, V_hat), *inputs))
        Wt, Vt = W_star - W_hat, V_star - V_hat
        Wt_dot, Vt_dot = -W_hat_dot, -V_hat_dot
        term_w = np.trace(Wt.T @ (Wt_dot / E - shp @ V_hat.T @ x @ e.T + sh @ e.T))
        term_v = np.trace(Vt.T @ (Vt_dot / Q + x @ e.T @ W_hat.T @ shp))
        scale = np.trace(Wt.T @ (sh @ e.T)) ** 2 + np.trace(Vt.T @ (x @ e.T @ W_hat.T @ shp)) ** 2
        assert abs(term_w + term_v) <= 1e-12 * (1.0 + math.sqrt(scale))


def test_network_helpers_follow_section_2():
    rng = np.random.default_rng(4)
    W, V, inputs = random_case(rng, 3)
    x, sh, shp, _ = explicit_network(W, V, inputs)
    np.testing.assert_allclose(nn_input(*inputs), x, rtol=0, atol=0)
    s = sigmoid(V.T @ np.array(x))
    np.testing.assert_allclose(sigma_hat(s), sh, rtol=1e-14)
    np.testing.assert_allclose(sigma_hat_prime(s), shp, rtol=1e-14)
    np.testing.assert_allclose(network_output(W, V, np.array(x)), W.T @ np.array(sh), rtol=1e-14)
    # sigma_hat' is the Jacobian of sigma_hat(V^T x) with respect to V^T x
    a = V.T @ np.array(x)
    step = 1e-6
    fd = np.column_stack([(sigma_hat(sigmoid(a + step * d)) - sigma_hat(sigmoid(a - step * d))) / (2 * step)
                          for d in np.eye(3)])
    np.testing.assert_allclose(fd, sigma_hat_prime(sigmoid(a)), atol=1e-9)


def test_weight_layout_and_initial_weights():
    layout = WeightLayout(5)
    assert layout.n_states == 6 * 2 + 11 * 5
    rng = np.random.default_rng(5)
    W, V, _ = random_case(rng, 5)
    W2, V2 = layout.unpack(layout.pack(W, V))
    np.testing.assert_array_equal(W2, W)
    np.testing.assert_array_equal(V2, V)
    assert layout.weight_norms(layout.pack(W, V)) == pytest.approx((np.linalg.norm(W), np.linalg.norm(V)))
    np.testing.assert_array_equal(ProposedLaw().initial_state(), np.zeros(67))
    z1 = LewisLaw(seed=7, init_scale=0.1).initial_state()
    np.testing.assert_array_equal(z1, LewisLaw(seed=7, init_scale=0.1).initial_state())
    assert 0.0 < np.max(np.abs(z1)) <= 0.1
    assert not np.array_equal(z1, LewisLaw(seed=8, init_scale=0.1).initial_state())


def test_sign_boundary_layer_and_torque_limit():
    z = np.zeros(ProposedLaw().n_states)
    zero, e = np.zeros(2), np.array([0.0, -0.02])
    # zero weights: the torque is the robust term alone; sgn(0) = 0
    np.testing.assert_array_equal(ProposedLaw().torque(z, e, zero, zero, zero, zero), [0.0, -160.0])
    np.testing.assert_allclose(ProposedLaw(phi=0.05).torque(z, e, zero, zero, zero, zero), [0.0, -64.0])
    np.testing.assert_allclose(ProposedLaw(phi=0.01).torque(z, e, zero, zero, zero, zero), [0.0, -160.0])
    np.testing.assert_allclose(ProposedLaw(tau_max=25.0).torque(z, e, zero, zero, zero, zero), [0.0, -25.0])


@pytest.mark.parametrize("kwargs", [dict(E=-1.0), dict(Kp=(160.0, -1.0)), dict(h=0), dict(phi=-0.1),
                                    dict(tau_max=float("nan")), dict(init_scale=-1.0)])
def test_invalid_proposed_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError):
        ProposedLaw(**kwargs)


@pytest.mark.parametrize("kwargs", [dict(F=-1.0), dict(Lambda=-10.0), dict(kappa=-1.0), dict(Zm=float("inf"))])
def test_invalid_lewis_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError):
        LewisLaw(**kwargs)


@pytest.mark.parametrize("law", [ProposedLaw(init_scale=0.5, seed=1), LewisLaw(init_scale=0.5, seed=1)],
                         ids=["proposed", "lewis"])
def test_rate_bound_bounds_the_jacobian_spectral_radius(law):
    rng = np.random.default_rng(6)
    for _ in range(5):
        z = rng.normal(size=law.n_states)
        inputs = tuple(rng.normal(size=2) for _ in range(5))
        step = 1e-7
        jac = np.column_stack([(law.derivative(z + step * d, *inputs) - law.derivative(z - step * d, *inputs))
                               / (2 * step) for d in np.eye(law.n_states)])
        assert np.max(np.abs(np.linalg.eigvals(jac))) <= law.rate_bound(z, *inputs)


@pytest.mark.parametrize("law", [ProposedLaw(init_scale=0.3, seed=2), LewisLaw(init_scale=0.3, seed=2)],
                         ids=["proposed", "lewis"])
def test_held_input_integration_matches_a_tight_reference(law):
    """RK4 substeps over one step with the paper's start-of-run inputs (the fastest learning) agree
    with an adaptive high-order solution of the same held-input ODE."""
    inputs = (np.array([0.0, 1.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]),
              np.array([0.0, -1.0]))
    z0 = law.initial_state()
    h = 2e-3
    z_rk4 = integrate_weights(law, z0, h, inputs)
    ref = solve_ivp(lambda t, w: law.derivative(w, *inputs), (0.0, h), z0, method="DOP853",
                    rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.max(np.abs(z_rk4 - ref)) <= 1e-7 * np.max(np.abs(ref - z0))
    tau_rk4, tau_ref = law.torque(z_rk4, *inputs), law.torque(ref, *inputs)
    np.testing.assert_allclose(tau_rk4, tau_ref, rtol=1e-9, atol=1e-9)


def test_diverging_weights_are_reported():
    law = ProposedLaw(E=1e300, Q=1e300)
    inputs = tuple(np.ones(2) for _ in range(5))
    assert integrate_weights(law, law.initial_state(), 1e-3, inputs) is None
