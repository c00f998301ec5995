"""Clamped-mass assumed modes of one flexible link (De Luca and Siciliano, the paper's refs [15, 16]).

Each link is an Euler-Bernoulli beam of uniform density ``rho`` and flexural rigidity ``EI``, clamped at
its hub (x = 0) and carrying at its tip (x = l) a mass ``M_L`` and a rotary inertia ``J_L``. With
w(x, t) = phi(x) exp(i omega t) and beta^4 = rho omega^2 / EI the mode shape is

    phi(x) = A (cos bx - cosh bx) + B (sin bx - sinh bx)        (satisfies phi(0) = phi'(0) = 0)

and the tip boundary conditions (moment and shear balance with the tip load) are

    EI phi''(l)  = + J_L omega^2 phi'(l)
    EI phi'''(l) = - M_L omega^2 phi(l)

whose 2x2 determinant in (A, B) is the transcendental frequency equation solved numerically here.

Normalisation (as De Luca and Siciliano): the generalised mass of each mode, tip load included,

    int_0^l rho phi_j phi_k dx + M_L phi_j(l) phi_k(l) + J_L phi_j'(l) phi_k'(l) = m delta_jk ,

equals the link mass m = rho l, so the modal stiffness is K_j = m omega_j^2. With this normalisation phi is
dimensionless and the modal coordinate delta (tip deflection d = sum phi_j(l) delta_j) is in metres.
Signs are fixed so that phi_j(l) > 0.
"""
import math
from dataclasses import dataclass
from typing import Any, Callable, List

import numpy as np
from numpy.typing import ArrayLike

_QUADRATURE_POINTS = 96


@dataclass(frozen=True)
class LinkModes:
    """Modes of one link and the modal integrals the kinetic energy needs.

    Arrays are indexed by mode j (0-based). ``omega`` in rad/s, ``frequency_hz`` in Hz.
    ``sigma[j] = int rho phi_j``, ``psi[j] = int rho x phi_j``, ``Phi[j, k] = int rho phi_j phi_k``
    (distributed link mass only), ``tip[j] = phi_j(l)``, ``tip_slope[j] = phi_j'(l)``.
    """

    beta: np.ndarray
    omega: np.ndarray
    frequency_hz: np.ndarray
    coefficients: np.ndarray  # (n, 2): A, B of each normalised mode
    sigma: np.ndarray
    psi: np.ndarray
    Phi: np.ndarray
    tip: np.ndarray
    tip_slope: np.ndarray
    stiffness: np.ndarray  # modal stiffness m omega^2, N/m

    def shape(self, x: ArrayLike, derivative: int = 0) -> np.ndarray:
        """phi_j^(derivative)(x) for every mode, shape (n, len(x))."""
        return np.array([_shape(b, a, bb, np.asarray(x, float), derivative)
                         for b, (a, bb) in zip(self.beta, self.coefficients)])


def _shape(b: float, A: float, B: float, x: Any, k: int) -> Any:
    """k-th x-derivative of A (cos bx - cosh bx) + B (sin bx - sinh bx)."""
    bx = b * x
    trig = [np.cos(bx), -np.sin(bx), -np.cos(bx), np.sin(bx)]
    hyp = [np.cosh(bx), np.sinh(bx)]
    c = trig[k % 4] - hyp[k % 2]
    s = trig[(k + 3) % 4] - hyp[(k + 1) % 2]
    return b ** k * (A * c + B * s)


def _boundary_matrix(b: float, length: float, rho: float, EI: float, M_L: float, J_L: float) -> np.ndarray:
    """Tip moment and shear balance (rows) for the unit shapes A = 1 and B = 1 (columns)."""
    omega2_over_EI = b ** 4 / rho
    cols = []
    for A, B in ((1.0, 0.0), (0.0, 1.0)):
        d0, d1, d2, d3 = (_shape(b, A, B, np.float64(length), k) for k in range(4))
        cols.append((d2 - J_L * omega2_over_EI * d1, d3 + M_L * omega2_over_EI * d0))
    return np.array(cols).T


def _frequency_function(b: float, length: float, rho: float, EI: float, M_L: float, J_L: float) -> float:
    """Determinant of the tip boundary conditions, scaled by cosh(bl)^2 to stay O(1)."""
    return np.linalg.det(_boundary_matrix(b, length, rho, EI, M_L, J_L)) / math.cosh(b * length) ** 2 / b ** 5


def clamped_mass_modes(n_modes: int, length: float, rho: float, EI: float, M_L: float = 0.0,
                       J_L: float = 0.0) -> LinkModes:
    """Solve the clamped-mass eigenproblem of one link and return its first ``n_modes`` modes."""
    if n_modes < 1:
        raise ValueError(f"n_modes must be >= 1, got {n_modes}")
    def f(b: float) -> float:
        with np.errstate(all="ignore"):
            return _frequency_function(b, length, rho, EI, M_L, J_L)
    roots: List[float] = []
    # The clamped-free roots are near (2k-1) pi / 2 / l; a tip load only lowers them, so a scan from
    # a small beta with a step well below pi / l brackets every root in order.
    grid = np.linspace(1e-3 / length, (n_modes + 1) * math.pi / length, 32 * (n_modes + 1))
    values = [f(b) for b in grid]
    for b0, b1, f0, f1 in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if f0 == 0.0 or f0 * f1 < 0.0:
            roots.append(_bisect(f, b0, b1))
            if len(roots) == n_modes:
                break
    if len(roots) < n_modes:
        raise ValueError(f"found only {len(roots)} of {n_modes} clamped-mass modes for l = {length:g} m, "
                         f"rho = {rho:g} kg/m, EI = {EI:g} N m^2, tip mass {M_L:g} kg, tip inertia {J_L:g} kg m^2: "
                         "parameters outside the range the modes can be computed in")
    beta = np.array(roots)
    omega = beta ** 2 * math.sqrt(EI / rho)

    nodes, weights = np.polynomial.legendre.leggauss(_QUADRATURE_POINTS)
    x = 0.5 * length * (nodes + 1.0)
    w = 0.5 * length * weights
    null_vectors = []
    for b in beta:
        # null vector of the boundary matrix: (A, B) orthogonal to its first row
        row = _boundary_matrix(b, length, rho, EI, M_L, J_L)[0]
        null_vectors.append(np.array([row[1], -row[0]]) / math.hypot(row[0], row[1]))
    coefficients = np.array(null_vectors)
    link_mass = rho * length
    for c, b in zip(coefficients, beta):
        phi = _shape(b, c[0], c[1], x, 0)
        tip, slope = (_shape(b, c[0], c[1], np.float64(length), k) for k in (0, 1))
        generalised_mass = rho * np.dot(w, phi * phi) + M_L * tip ** 2 + J_L * slope ** 2
        c *= math.sqrt(link_mass / generalised_mass) * (1.0 if tip > 0 else -1.0)
    phi = np.array([_shape(b, c[0], c[1], x, 0) for b, c in zip(beta, coefficients)])
    tip = np.array([_shape(b, c[0], c[1], np.float64(length), 0) for b, c in zip(beta, coefficients)])
    slope = np.array([_shape(b, c[0], c[1], np.float64(length), 1) for b, c in zip(beta, coefficients)])
    modes = LinkModes(
        beta=beta, omega=omega, frequency_hz=omega / (2 * math.pi), coefficients=coefficients,
        sigma=rho * phi @ w, psi=rho * phi @ (w * x), Phi=rho * (phi * w) @ phi.T,
        tip=tip, tip_slope=slope, stiffness=link_mass * omega ** 2,
    )
    if not all(np.all(np.isfinite(a)) for a in (modes.omega, modes.sigma, modes.psi, modes.Phi, modes.tip,
                                                 modes.tip_slope, modes.stiffness)):
        raise ValueError(f"the clamped-mass modes for l = {length:g} m, rho = {rho:g} kg/m, EI = {EI:g} N m^2 "
                         "are not finite: parameters outside the range the modes can be computed in")
    return modes


def _bisect(f: Callable[[float], float], a: float, b: float, tol: float = 1e-14) -> float:
    fa = f(a)
    for _ in range(200):
        mid = 0.5 * (a + b)
        fm = f(mid)
        if fa * fm <= 0.0:
            b = mid
        else:
            a, fa = mid, fm
        if b - a < tol * max(1.0, abs(a)):
            break
    return 0.5 * (a + b)
