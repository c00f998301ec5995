"""Dynamics of the planar two-link flexible arm (paper section 3, eq. 1; refs [15, 16]).

    M(q) qddot + C(q, qdot) qdot + D qdot + K q = B tau                                   (eq. 1)

with q = [theta1, theta2, delta_11 .. delta_1N1, delta_21 .. delta_2N2], the arm in the horizontal plane
(G = 0), B = [I_2; 0] and, as in the paper, structural damping D = c sqrt(K) on the modes, plus an optional
viscous joint friction. M and C come from the exact kinetic energy (``arm_terms``, generated); the modes
from the clamped-mass eigenproblem (``modes``). The output of the paper is the redefined tip angle

    y_i = theta_i + alpha d_i / l_i ,   d_i = sum_j phi_ij(l_i) delta_ij                     (section 3)

The model assumes small deflections (linear beam theory, no centrifugal stiffening); ``deflection_ratio``
|d_i| / l_i measures how far a state is from that assumption.
"""
import math
from dataclasses import dataclass, field, fields
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike

from . import arm_terms, native_library
from .modes import clamped_mass_modes

MAX_MODES = 4

#: A per-joint quantity (torques): a numpy array or a sequence of floats.
JointVector = Union[np.ndarray, Sequence[float]]


@dataclass(frozen=True)
class ArmParameters:
    """Physical constants, per link where they are per link. Defaults: the paper's section 5."""

    rho: tuple = (0.2, 0.2)       # link linear density, kg/m
    l: tuple = (0.5, 0.5)         # link length, m
    m: tuple = (0.1, 0.1)         # link mass, kg
    m_h: tuple = (1.0, 1.0)       # hub mass, kg (hub 1 sits at the base and does not move)
    J_o: tuple = (0.0083, 0.0083)  # link inertia about its hub, kg m^2
    J_h: tuple = (0.1, 0.1)       # hub inertia, kg m^2 (turns with its own link)
    EI: tuple = (1.0, 1.0)        # flexural rigidity, N m^2
    m_p: float = 0.0              # payload mass, kg
    J_p: float = 0.0              # payload inertia, kg m^2
    J_s2: float = 0.0             # part of motor 2's inertia fixed to link 1's tip (a stator), kg m^2
    damping: float = 0.2          # c in D = c sqrt(K)
    joint_friction: tuple = (0.0, 0.0)  # viscous joint friction, N m s / rad
    N: tuple = (2, 2)             # assumed modes per link, 1..4

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range parameter."""
        for f in fields(self):
            value = getattr(self, f.name)
            for i, v in enumerate(value if isinstance(value, tuple) else (value,)):
                label = f"{f.name}[{i + 1}]" if isinstance(value, tuple) else f.name
                if not math.isfinite(v):
                    raise ValueError(f"{label} = {v} is not finite")
                positive = f.name in ("rho", "l", "m", "EI")
                if (positive and v <= 0) or v < 0:
                    raise ValueError(f"{label} = {v} must be {'> 0' if positive else '>= 0'}")
                if f.name == "N" and (int(v) != v or not 1 <= v <= MAX_MODES):
                    raise ValueError(f"{label} = {v} must be an integer in 1..{MAX_MODES}")


@dataclass
class ArmOutputs:
    """Measured quantities of one state (see ``ArmModel.outputs``)."""

    theta: np.ndarray
    theta_dot: np.ndarray
    delta: np.ndarray        # (2, MAX_MODES), zero beyond N_i
    delta_dot: np.ndarray
    d: np.ndarray            # tip deflection, m
    d_dot: np.ndarray
    y: np.ndarray            # redefined output theta + alpha d / l
    y_dot: np.ndarray
    y_tip: np.ndarray        # true tip angle theta + d / l (alpha = 1)
    tip_x: float
    tip_y: float
    deflection_ratio: np.ndarray = field(default_factory=lambda: np.zeros(2))


class ArmModel:
    """The arm for one parameter set: modes solved once, then M, C qdot, K, D and the state derivative."""

    def __init__(self, params: ArmParameters = ArmParameters()) -> None:
        params.validate()
        self.params = p = params
        n1, n2 = (int(n) for n in p.N)
        loads = ((p.m_h[1] + p.m[1] + p.m_p, p.J_h[1] + p.J_o[1] + p.J_p + p.m_p * p.l[1] ** 2 + p.J_s2),
                 (p.m_p, p.J_p))
        self.modes = [clamped_mass_modes(n, p.l[i], p.rho[i], p.EI[i], *loads[i])
                      for i, n in enumerate((n1, n2))]
        self.n_modes = (n1, n2)
        self.n_q = 2 + n1 + n2
        self._mode_slices = (slice(2, 2 + n1), slice(2 + n1, 2 + n1 + n2))
        generated = arm_terms.terms(n1, n2)
        #: ``terms(q, qd, p, M, h)`` fills M(q) and h = C(q, qd) qd (the Python twin of the C library)
        self.terms = generated.mass_and_bias
        self._coriolis_matrix = generated.coriolis_matrix
        #: the parameter tuple ``p`` of ``terms``
        self.terms_parameters = tuple(float(self._terms_parameters()[name]) for name in generated.PARAMETER_NAMES)
        self._p_array = native_library.as_c_array(self.terms_parameters)
        k = np.concatenate([np.zeros(2)] + [md.stiffness for md in self.modes])
        self.K = np.diag(k)
        self.D = np.diag(np.concatenate([np.asarray(p.joint_friction, float),
                                         p.damping * np.sqrt(k[2:])]))
        self._k = k
        self._d = np.diag(self.D).copy()
        self._tip = [md.tip for md in self.modes]
        self._tip_slope = self.modes[0].tip_slope

    def _terms_parameters(self) -> Dict[str, float]:
        p = self.params
        values = dict(m_h2=p.m_h[1], J_h1=p.J_h[0], J_h2=p.J_h[1], J_s2=p.J_s2, m_p=p.m_p, J_p=p.J_p)
        for i, md in enumerate(self.modes, start=1):
            values.update({f"m{i}": p.m[i - 1], f"mc{i}": p.m[i - 1] * p.l[i - 1] / 2,
                           f"Jo{i}": p.J_o[i - 1], f"l{i}": p.l[i - 1]})
            for j in range(len(md.sigma)):
                values.update({f"sigma{i}_{j}": md.sigma[j], f"psi{i}_{j}": md.psi[j],
                               f"tip{i}_{j}": md.tip[j], f"slope{i}_{j}": md.tip_slope[j]})
                for k in range(j, len(md.sigma)):
                    values[f"Phi{i}_{j}{k}"] = md.Phi[j, k]
        return values

    @property
    def frequencies_hz(self) -> List[np.ndarray]:
        """Clamped-mass natural frequencies, one array per link."""
        return [md.frequency_hz for md in self.modes]

    def mass_and_bias(self, q: ArrayLike, qd: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
        """(M(q), C(q, qdot) qdot) in one evaluation."""
        M, h = np.empty((self.n_q, self.n_q)), np.empty(self.n_q)
        q, qd = native_library.as_c_array(q), native_library.as_c_array(qd)
        lib = native_library.library()
        if lib is None:
            self.terms(q, qd, self.terms_parameters, M, h)
        else:
            ptr = native_library.pointer
            lib.flexarm_mass_and_bias(*self.n_modes, ptr(q), ptr(qd), ptr(self._p_array), ptr(M), ptr(h))
        return M, h

    def mass_matrix(self, q: ArrayLike) -> np.ndarray:
        """M(q), symmetric positive definite."""
        return self.mass_and_bias(q, np.zeros(self.n_q))[0]

    def coriolis_matrix(self, q: ArrayLike, qd: ArrayLike) -> np.ndarray:
        """C(q, qdot) in Christoffel form (Mdot - 2C skew-symmetric)."""
        C = np.empty((self.n_q, self.n_q))
        self._coriolis_matrix(np.asarray(q, float), np.asarray(qd, float), self.terms_parameters, C)
        return C

    def acceleration(self, q: np.ndarray, qd: np.ndarray, tau: JointVector) -> np.ndarray:
        """qddot = M^-1 (B tau - C qdot - D qdot - K q)."""
        M, h = self.mass_and_bias(q, qd)
        rhs = -h - self._d * qd - self._k * q
        rhs[0] += tau[0]
        rhs[1] += tau[1]
        return np.linalg.solve(M, rhs)

    def derivative(self, x: np.ndarray, tau: JointVector) -> np.ndarray:
        """dx/dt of the state x = [q, qdot] under the joint torques tau."""
        n = self.n_q
        return np.concatenate([x[n:], self.acceleration(x[:n], x[n:], tau)])

    def energy(self, x: np.ndarray) -> float:
        """Kinetic plus elastic energy, J."""
        n = self.n_q
        q, qd = x[:n], x[n:]
        return 0.5 * qd @ self.mass_matrix(q) @ qd + 0.5 * q @ (self._k * q)

    def initial_state(self, theta: ArrayLike = (0.0, 0.0), theta_dot: ArrayLike = (0.0, 0.0),
                      delta: Optional[ArrayLike] = None, delta_dot: Optional[ArrayLike] = None) -> np.ndarray:
        """State vector from joint angles/rates and (2, MAX_MODES) modal arrays (zero by default)."""
        x = np.zeros(2 * self.n_q)
        x[0:2], x[self.n_q:self.n_q + 2] = theta, theta_dot
        for values, offset in ((delta, 0), (delta_dot, self.n_q)):
            if values is not None:
                for i, sl in enumerate(self._mode_slices):
                    x[offset + sl.start:offset + sl.stop] = np.asarray(values)[i, :self.n_modes[i]]
        return x

    def tip_deflections(self, x: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(d, d_dot): tip deflection of each link and its rate."""
        n = self.n_q
        d = np.array([self._tip[i] @ x[sl] for i, sl in enumerate(self._mode_slices)])
        d_dot = np.array([self._tip[i] @ x[n + sl.start:n + sl.stop] for i, sl in enumerate(self._mode_slices)])
        return d, d_dot

    def outputs(self, x: np.ndarray, alpha: float = 1.0) -> ArmOutputs:
        """Everything the plant reports for state x (section 3's redefined output with ``alpha``)."""
        n = self.n_q
        p = self.params
        length = np.asarray(p.l, float)
        d, d_dot = self.tip_deflections(x)
        delta = np.zeros((2, MAX_MODES))
        delta_dot = np.zeros((2, MAX_MODES))
        for i, sl in enumerate(self._mode_slices):
            delta[i, :self.n_modes[i]] = x[sl]
            delta_dot[i, :self.n_modes[i]] = x[n + sl.start:n + sl.stop]
        theta, theta_dot = x[0:2], x[n:n + 2]
        s1 = self._tip_slope @ x[self._mode_slices[0]]
        a1, a2 = theta[0], theta[0] + s1 + theta[1]
        tip_x = length[0] * math.cos(a1) - d[0] * math.sin(a1) + length[1] * math.cos(a2) - d[1] * math.sin(a2)
        tip_y = length[0] * math.sin(a1) + d[0] * math.cos(a1) + length[1] * math.sin(a2) + d[1] * math.cos(a2)
        return ArmOutputs(
            theta=theta.copy(), theta_dot=theta_dot.copy(), delta=delta, delta_dot=delta_dot, d=d, d_dot=d_dot,
            y=theta + alpha * d / length, y_dot=theta_dot + alpha * d_dot / length, y_tip=theta + d / length,
            tip_x=tip_x, tip_y=tip_y, deflection_ratio=np.abs(d) / length,
        )

    def divergence(self, x: np.ndarray, divergence_ratio: float) -> Optional[str]:
        """Why state x has left the sane range of the model, or None.

        The range: a finite state whose tip deflection ratios |d_i| / l_i stay at or below
        ``divergence_ratio``. Used by the plant FMU and the monolithic engine alike.
        """
        if not np.all(np.isfinite(x)):
            return NON_FINITE_STATE
        return ratio_divergence(np.abs(self.tip_deflections(x)[0]) / np.asarray(self.params.l, float),
                                divergence_ratio)


#: Why a state with a non-finite entry left the model's range (``ArmModel.divergence``).
NON_FINITE_STATE = "the state became non-finite"


def ratio_divergence(ratio: np.ndarray, divergence_ratio: float) -> Optional[str]:
    """Why tip deflection ratios |d_i| / l_i `ratio` are beyond `divergence_ratio`, or None."""
    if np.any(ratio > divergence_ratio):
        i = int(np.argmax(ratio))
        return f"|d[{i + 1}]| / l[{i + 1}] = {ratio[i]:.3g} exceeds divergence_ratio = {divergence_ratio:g}"
    return None
