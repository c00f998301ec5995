"""The implicit master's pieces that need no FMU: torn inputs of a wiring, the interface solve on
known maps (smooth stiff, switching), and the predictor."""
import numpy as np
import pytest

from flexarm.orchestration.cosim.implicit_native import _pinv
from flexarm.orchestration.cosim.interface_solver import PRECISION, InterfaceSolver, Predictor, inverse
from flexarm.orchestration.cosim.torn_inputs import torn_inputs

# The paper's loop as the master sees it, in its visiting order (trajectory, plant, controller), with
# row positions: trajectory 0-5 (y_d, y_d_dot, y_d_ddot), plant 6-11 (y[2], y_dot[2], energy, tip_x),
# controller 12-15 (tau[2], e[2]); the controller reads y, y_dot and the trajectory, the plant tau.
PAPER_LOOP = [((), range(0, 6)), ((12, 13), range(6, 12)), ((6, 7, 8, 9, 0, 1, 2, 3, 4, 5), range(12, 16))]


def test_torn_inputs_of_the_paper_loop():
    torn = torn_inputs(PAPER_LOOP)
    assert torn.interface == (12, 13)            # the controller's torques feed the plant's torn inputs
    assert torn.holders == (1,) and torn.followers == (2,) and torn.trailing == (2,)
    assert torn.looped == (1, 2)                 # the trajectory steps once per step
    assert torn.probes == (6, 7, 8, 9)           # what the controller reads of the plant (not energy, tip_x)
    assert torn.sensed == (1,)


def test_a_chain_without_feedback_has_nothing_to_iterate():
    torn = torn_inputs([((), range(0, 2)), ((0, 1), range(2, 3)), ((2,), range(3, 4))])
    assert torn.interface == () and torn.looped == () and torn.holders == ()


def test_an_instance_fed_by_the_loop_is_looped_and_one_beside_it_is_not():
    # 0 trajectory, 1 plant (torn input from 2), 2 controller, 3 monitor of the plant, 4 monitor of 0
    wiring = PAPER_LOOP[:2] + [PAPER_LOOP[2], ((6,), range(16, 17)), ((0,), range(17, 18))]
    torn = torn_inputs(wiring)
    assert torn.looped == (1, 2, 3) and torn.trailing == (2, 3)
    assert 4 not in torn.looped


def _solver(n, rtol=1e-6, atol=1e-9):
    return InterfaceSolver(n, rtol, atol, np.ones(n))


def test_the_inverse_by_elimination_and_its_pseudo_inverse_fallback():
    J = np.array([[4.0, -2.0, 1.0], [3.0, 6.0, -4.0], [2.0, 1.0, 8.0]])
    np.testing.assert_allclose(inverse(J) @ J, np.eye(3), atol=1e-15)
    singular = np.array([[0.0, 2.0], [0.0, 1.0]])      # a zero pivot: numpy's pseudo-inverse
    np.testing.assert_allclose(inverse(singular), np.linalg.pinv(singular), rtol=0, atol=0)
    # a singular J that is not finite: no exception (none could cross the C steps' callback), NaN, so
    # the Newton step made with it ends the run as diverged on both paths
    broken = np.array([[0.0, np.inf], [0.0, 1.0]])
    assert np.isnan(inverse(broken)).all()
    out = np.zeros((2, 2))
    _pinv(2, np.ctypeslib.as_ctypes(broken.ravel()), np.ctypeslib.as_ctypes(out.ravel()))
    assert np.isnan(out).all()


def test_newton_solves_a_stiff_smooth_coupling():
    # G(U) = b - K U with a stiff K (the explicit fixed point iteration diverges: |eig K| >> 1)
    K = np.array([[47.0, 3.0], [2.0, 30.0]])
    b = np.array([5.0, -2.0])
    solver = _solver(2)
    U = solver.solve(lambda U: b - K @ U, np.zeros(2), b.copy())
    exact = np.linalg.solve(np.eye(2) + K, b)
    assert np.allclose(U, exact, rtol=0, atol=PRECISION * solver.tolerance(exact).max() * 10)
    assert not solver.switching.any()


def _switched(g, Kp, surface, slope=0.0):
    """G(U) = g + slope U - Kp sgn(U - surface), per component: a sgn feedthrough on an output
    increasing with U (the switching function is surface - U)."""
    return lambda U: g + slope * U - Kp * np.sign(U - surface)


@pytest.mark.parametrize("start", [-150.0, 0.0, 37.0, 150.0])
def test_a_jump_without_root_gives_the_filippov_value(start):
    # |g - surface| < Kp: neither side has a root, the consistent value is the surface itself
    g, Kp, surface = np.array([10.0, -3.0]), 160.0, np.array([40.0, 1.5])
    G = _switched(g, Kp, surface, slope=0.05)
    solver = InterfaceSolver(2, 1e-3, 1e-3, np.ones(2))
    U = np.full(2, start)
    for _ in range(4):                    # the master solves again from each new point
        U = solver.solve(G, U, G(U))
    assert np.all(solver.switching)
    assert np.all(np.abs(U - surface) <= solver.tolerance(surface))
    # Filippov: U lies between the two one-sided values of G at the jump
    below, above = G(surface - 1e-9), G(surface + 1e-9)
    assert np.all((np.minimum(below, above) <= U) & (U <= np.maximum(below, above)))


def test_a_jump_with_a_root_on_one_side_gives_that_root():
    # g - surface > Kp: no root below the surface (G = g + Kp there), the root g - Kp lies above it
    g, Kp, surface = np.array([300.0]), 160.0, np.array([40.0])
    G = _switched(g, Kp, surface)
    solver = InterfaceSolver(1, 1e-6, 1e-9, np.ones(1))
    U = np.array([0.0])
    for _ in range(4):
        U = solver.solve(G, U, G(U))
    assert U == pytest.approx(g - Kp, abs=1e-6)
    assert not solver.switching.any()


def test_the_predictor_extrapolates_an_alternating_sequence_with_a_drifting_amplitude():
    predictor = Predictor(1)
    k = np.arange(40)
    sequence = 3.0 + 0.01 * k + (120.0 - 0.5 * k) * (-1.0) ** k     # c + d k + (b + b' k) (-1)^k
    for value in sequence[:30]:
        predictor.accept(np.array([value]))
    predicted, _ = predictor.predict(np.array([0.0]))
    assert predicted[0] == pytest.approx(sequence[30], abs=1e-9)


def test_the_predictor_starts_from_the_given_values():
    predicted, error = Predictor(2).predict(np.array([1.0, 2.0]))
    assert predicted.tolist() == [1.0, 2.0] and error.tolist() == [0.0, 0.0]
