"""Torques and weight tuning laws of the two NN tip controllers of the paper.

Both controllers feed the network of :mod:`.nn` with x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot] and
share one structure, written here once in terms of a training signal q (2-vector):

    tau   = W^T sigma_hat(V^T x) + robust term
    W_dot = Gamma_W (sigma_hat - sigma_hat' V^T x) q^T - leak_W W
    V_dot = Gamma_V x (sigma_hat'^T W q)^T             - leak_V V

* :class:`ProposedLaw` (section 4, Theorem 1): q = e, robust term Kp sgn(e) (eq. 8), Gamma_W = E,
  Gamma_V = Q, no leakage (eq. 9, 10; note x e^T W^T sigma_hat' = x (sigma_hat'^T W e)^T).
* :class:`LewisLaw` (section 5, eq. 11 and the laws after it): q = r = e_dot + Lambda e,
  robust term Kv r - v with v = -Kz (||Z||_F + Zm) r, Gamma_W = F, Gamma_V = G, leakage
  leak_W = kappa F ||r||, leak_V = kappa G ||r|| (kappa is the paper's k).

E, Q, F and G are the paper's diagonal learning-rate matrices, all multiples of the identity in the
paper (E = Q = 90 I, F = G = 1000 I), so they are scalar gains here.

The weights are the flat state vector z of :class:`.nn.WeightLayout`. Every method takes the
controller inputs as 2-vectors: tracking error e = y_d - y (eq. 6), its derivative
e_dot = y_d_dot - y_dot (eq. 7) and the desired trajectory y_d, y_d_dot, y_d_ddot.
:meth:`NNTuningLaw.torque_and_derivative` is the cheap combined evaluation for the right-hand side of
a closed-loop ODE; :meth:`NNTuningLaw.rate_bound` bounds how fast the weights can move, which sets
the substeps of :func:`.integrator.integrate_weights`.
"""

import math
from typing import Optional, Tuple, cast

import numpy as np
from numpy.typing import ArrayLike

from .nn import N_INPUTS, N_JOINTS, WeightLayout, sigmoid


def _joint_vector(name: str, value: ArrayLike) -> np.ndarray:
    """A per-joint gain as a float 2-vector (a scalar is used for both joints), checked >= 0."""
    vec = np.broadcast_to(np.asarray(value, dtype=float), (N_JOINTS,)).copy()
    if not np.all(np.isfinite(vec)) or np.any(vec < 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return vec


def _scalar_gain(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return value


class NNTuningLaw:
    """Common evaluation of the torque and of the weight tuning ODE (see the module docstring).

    Subclasses define the training signal, the robust torque term and the leakage gain.
    """

    def __init__(self, gamma_w: float, gamma_v: float, h: int = 5, tau_max: float = 0.0, seed: int = 0,
                 init_scale: float = 0.0) -> None:
        self.layout = WeightLayout(h)
        self.h = self.layout.h
        self.n_states = self.layout.n_states
        self.gamma_w = gamma_w
        self.gamma_v = gamma_v
        self.tau_max = _scalar_gain("tau_max", tau_max)
        self.seed = int(seed)
        self.init_scale = _scalar_gain("init_scale", init_scale)
        self._n_w = self.layout.n_w
        self._x = np.ones(N_INPUTS)
        self._x_column = self._x[:, None]

    def _nn_input(self, e: np.ndarray, e_dot: np.ndarray, y_d: np.ndarray, y_d_dot: np.ndarray,
                  y_d_ddot: np.ndarray) -> np.ndarray:
        """x of nn.nn_input written into a buffer owned by the law (cheaper than concatenating)."""
        x = self._x
        x[1:3] = e
        x[3:5] = e_dot
        x[5:7] = y_d
        x[7:9] = y_d_dot
        x[9:11] = y_d_ddot
        return x

    # -- hooks ---------------------------------------------------------------------------------
    def training_signal(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        """The error that drives the weight tuning (e for the proposed law, r for Lewis's)."""
        raise NotImplementedError

    def robust_torque(self, z: np.ndarray, e: np.ndarray, signal: np.ndarray) -> np.ndarray:
        """The torque added to the network output, given the training signal."""
        raise NotImplementedError

    def leakage(self, signal: np.ndarray) -> Tuple[float, float]:
        """Leakage gains (leak_W, leak_V) of the tuning laws, given the training signal."""
        raise NotImplementedError

    # -- interface -----------------------------------------------------------------------------
    def initial_state(self) -> np.ndarray:
        """Initial flat weight vector (zero by default, the paper's choice; see WeightLayout)."""
        return self.layout.initial_state(self.seed, self.init_scale)

    def weight_norms(self, z: np.ndarray) -> Tuple[float, float]:
        """(||W||_F, ||V||_F) of the weight vector z."""
        return self.layout.weight_norms(z)

    def torque(self, z: np.ndarray, e: np.ndarray, e_dot: np.ndarray, y_d: np.ndarray, y_d_dot: np.ndarray,
               y_d_ddot: np.ndarray) -> np.ndarray:
        """Control torque tau (N.m, shape (2,)) for weights z and the current inputs."""
        return cast(np.ndarray, self.torque_and_derivative(z, e, e_dot, y_d, y_d_dot, y_d_ddot, derivative=False)[0])

    def derivative(self, z: np.ndarray, e: np.ndarray, e_dot: np.ndarray, y_d: np.ndarray, y_d_dot: np.ndarray,
                   y_d_ddot: np.ndarray) -> np.ndarray:
        """Weight tuning ODE right-hand side dz/dt (shape (n_states,))."""
        return cast(np.ndarray, self.torque_and_derivative(z, e, e_dot, y_d, y_d_dot, y_d_ddot, torque=False)[1])

    def torque_and_derivative(self, z: np.ndarray, e: np.ndarray, e_dot: np.ndarray, y_d: np.ndarray,
                              y_d_dot: np.ndarray, y_d_ddot: np.ndarray, torque: bool = True,
                              derivative: bool = True) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(tau, dz/dt) evaluated together, sharing the hidden layer; an entry not asked for is None."""
        g, dz = self.network_and_derivative(z, e, e_dot, y_d, y_d_dot, y_d_ddot, derivative)
        tau = None
        if torque:
            tau = self.limited(g + self.robust_torque(z, e, self.training_signal(e, e_dot)))
        return tau, dz

    def limited(self, tau: np.ndarray) -> np.ndarray:
        """The torque after the limit |tau_i| <= tau_max (unchanged when tau_max = 0)."""
        return np.clip(tau, -self.tau_max, self.tau_max) if self.tau_max > 0.0 else tau

    def switching_gains(self) -> Optional[np.ndarray]:
        """Gains k (2-vector) of a discontinuous torque term k_i sgn(e_i), or None when the torque is a
        continuous function of the inputs. An integrator of the closed loop uses them to treat the
        switching exactly (see ``ProposedLaw``)."""
        return None

    def feedback_gains(self, z: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """(K_d, Lambda), 2-vectors, when the torque at weights z has the linear part
        K_d (e_dot + Lambda e) in the errors; None when it has no linear part in them."""
        return None

    def network_and_derivative(self, z: np.ndarray, e: np.ndarray, e_dot: np.ndarray, y_d: np.ndarray,
                               y_d_dot: np.ndarray, y_d_ddot: np.ndarray,
                               derivative: bool = True) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """(g, dz/dt): the network output g = W^T sigma_hat(V^T x) (the torque without robust term and
        limit) and the weight tuning ODE, which is None when not asked for.

        Written for small arrays: a handful of numpy calls on views of z, no matrix of sigma_hat'
        (its structure, zero first row over a diagonal, is applied elementwise).
        """
        x = self._nn_input(e, e_dot, y_d, y_d_dot, y_d_ddot)
        n_w = self._n_w
        W = z[:n_w].reshape(self.h + 1, N_JOINTS)
        V = z[n_w:].reshape(N_INPUTS, self.h)
        a = x @ V                                    # V^T x
        s = sigmoid(a)                               # sigma(V^T x); sigma_hat = [1; s]
        g = W[0] + s @ W[1:]                         # W^T sigma_hat
        dz = None
        if derivative:
            signal = self.training_signal(e, e_dot)
            ds = s * (1.0 - s)                       # diagonal of sigma_hat'
            signal_w = self.gamma_w * signal
            dz = np.empty(self.n_states)
            dW = dz[:n_w].reshape(self.h + 1, N_JOINTS)
            dW[0] = signal_w                         # bias row: sigma_hat_0 = 1, sigma_hat'_0 = 0
            np.multiply((s - ds * a)[:, None], signal_w, out=dW[1:])          # eq. 9, hidden rows
            np.multiply(self._x_column, ds * (W[1:] @ (self.gamma_v * signal)),  # eq. 10
                        out=dz[n_w:].reshape(N_INPUTS, self.h))
            leak_w, leak_v = self.leakage(signal)
            if leak_w or leak_v:
                dz[:n_w] -= leak_w * z[:n_w]
                dz[n_w:] -= leak_v * z[n_w:]
        return g, dz

    def rate_bound(self, z: np.ndarray, e: np.ndarray, e_dot: np.ndarray, y_d: np.ndarray, y_d_dot: np.ndarray,
                   y_d_ddot: np.ndarray) -> float:
        """Upper bound (1/s) of the spectral radius of the Jacobian d(dz/dt)/dz at z, inputs held.

        The sum of the norms of the Jacobian blocks, with a = V^T x, sigmoid outputs s, training
        signal q, W_1 = W without its bias row, d = s (1 - s) and g = s - d a:
        ||dW_dot/dV|| = Gamma_W ||q|| ||x|| max_j |g'(a_j)|,   g' = -a d (1 - 2 s),
        ||dV_dot/dW|| <= Gamma_V ||x|| ||q|| max_j d_j,
        ||dV_dot/dV|| <= Gamma_V ||x||^2 max_j |d'(a_j) (W_1 q)_j| + leak_V,   d' = d (1 - 2 s),
        ||dW_dot/dW|| = leak_W.
        """
        x = self._nn_input(e, e_dot, y_d, y_d_dot, y_d_ddot)
        signal = self.training_signal(e, e_dot)
        a = x @ z[self._n_w:].reshape(N_INPUTS, self.h)
        s = sigmoid(a)
        d = s * (1.0 - s)
        d_prime = d * (1.0 - 2.0 * s)
        W1 = z[N_JOINTS:self._n_w].reshape(self.h, N_JOINTS)
        norm_x = math.sqrt(x @ x)
        norm_q = math.sqrt(signal @ signal)
        leak_w, leak_v = self.leakage(signal)
        return (norm_x * (self.gamma_w * norm_q * float(np.max(np.abs(a * d_prime)))
                          + self.gamma_v * norm_q * float(np.max(d))
                          + self.gamma_v * norm_x * float(np.max(np.abs(d_prime * (W1 @ signal)))))
                + leak_w + leak_v)


class ProposedLaw(NNTuningLaw):
    """Proposed controller without filtered error (eq. 8-10, Theorem 1).

    tau = W^T sigma_hat(V^T x) + Kp sgn(e)                      (eq. 8, R = Kp sgn(e))
    W_dot = E sigma_hat e^T - E sigma_hat' V^T x e^T             (eq. 9)
    V_dot = Q x e^T W^T sigma_hat'                               (eq. 10)

    Paper values (section 5): Kp = diag(160, 160), E = Q = 90 I, h = 5. ``phi`` = 0 is the paper's
    sgn (sgn(0) = 0); phi > 0 (rad) replaces sgn(e) by sat(e / phi), a boundary layer that removes the
    chattering of the discontinuous term at the price of a small residual error (not in the paper).
    ``tau_max`` > 0 (N.m) clips each torque to [-tau_max, tau_max] (not in the paper; the tuning laws
    still use the unclipped error).
    """

    def __init__(self, Kp: ArrayLike = 160.0, E: float = 90.0, Q: float = 90.0, h: int = 5, phi: float = 0.0,
                 tau_max: float = 0.0, seed: int = 0, init_scale: float = 0.0) -> None:
        super().__init__(_scalar_gain("E", E), _scalar_gain("Q", Q), h, tau_max, seed, init_scale)
        self.Kp = _joint_vector("Kp", Kp)
        self.phi = _scalar_gain("phi", phi)

    def training_signal(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        return e

    def robust_torque(self, z: np.ndarray, e: np.ndarray, signal: np.ndarray) -> np.ndarray:
        if self.phi > 0.0:
            return self.Kp * np.clip(e / self.phi, -1.0, 1.0)
        return self.Kp * np.sign(e)

    def switching_gains(self) -> Optional[np.ndarray]:
        return None if self.phi > 0.0 else self.Kp

    def leakage(self, signal: np.ndarray) -> Tuple[float, float]:
        return 0.0, 0.0


class LewisLaw(NNTuningLaw):
    """Lewis's filtered-error NN controller extended to the flexible arm (eq. 11, section 5).

    r = e_dot + Lambda e
    tau = W^T sigma_hat(V^T x) + Kv r - v,   v = -Kz (||Z||_F + Zm) r,
          ||Z||_F^2 = ||W||_F^2 + ||V||_F^2 (Z = diag{W, V})                       (eq. 11)
    W_dot = F sigma_hat r^T - F sigma_hat' V^T x r^T - kappa F ||r|| W
    V_dot = G x (sigma_hat'^T W r)^T - kappa G ||r|| V

    Paper values: Kz = 0.1, Zm = 1000, Lambda = diag(10, 10), F = G = 1000 I, kappa = k = 1,
    Kv = diag(10, 10), h = 5. ``tau_max`` as in :class:`ProposedLaw`.
    """

    def __init__(self, Kv: ArrayLike = 10.0, Lambda: ArrayLike = 10.0, F: float = 1000.0, G: float = 1000.0,
                 kappa: float = 1.0, Kz: float = 0.1, Zm: float = 1000.0, h: int = 5, tau_max: float = 0.0,
                 seed: int = 0, init_scale: float = 0.0) -> None:
        super().__init__(_scalar_gain("F", F), _scalar_gain("G", G), h, tau_max, seed, init_scale)
        self.Kv = _joint_vector("Kv", Kv)
        self.Lambda = _joint_vector("Lambda", Lambda)
        self.kappa = _scalar_gain("kappa", kappa)
        self.Kz = _scalar_gain("Kz", Kz)
        self.Zm = _scalar_gain("Zm", Zm)

    def training_signal(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        return e_dot + self.Lambda * e               # filtered error r

    def robust_torque(self, z: np.ndarray, e: np.ndarray, signal: np.ndarray) -> np.ndarray:
        return (self.Kv + self.Kz * (math.sqrt(z @ z) + self.Zm)) * signal     # Kv r - v

    def feedback_gains(self, z: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        return self.Kv + self.Kz * (math.sqrt(z @ z) + self.Zm), self.Lambda

    def leakage(self, signal: np.ndarray) -> Tuple[float, float]:
        norm_r = math.sqrt(signal @ signal)
        return self.kappa * self.gamma_w * norm_r, self.kappa * self.gamma_v * norm_r
