"""Three-layer neural network g(x) = W^T sigma(V^T x) of the paper, section 2.

Conventions used throughout the controller package (two joints, h hidden neurons):

* NN input (section 5): x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot]^T, an 11-vector
  ``[1, e1, e2, e_dot1, e_dot2, y_d1, y_d2, y_d_dot1, y_d_dot2, y_d_ddot1, y_d_ddot2]``.
  The leading 1 makes the first row of V the hidden-layer thresholds.
* V is the (11 x h) input-to-hidden weight matrix, a = V^T x the hidden activations and
  s = 1 / (1 + exp(-a)) the sigmoid outputs (section 2).
* The hidden output seen by the output layer is augmented with a bias,
  sigma_hat = [1; s] ((h+1)-vector), so W is the ((h+1) x 2) hidden-to-output matrix and its first
  row is the output thresholds.
* sigma_hat' is the ((h+1) x h) Jacobian of sigma_hat with respect to a: a zero first row (the bias
  does not depend on a) above diag(s (1 - s)).

The weights of a controller are stored as one flat state vector z = [vec(W); vec(V)] (row-major),
which is what the weight tuning ODEs integrate; :class:`WeightLayout` converts between the two.
"""

from typing import Tuple

import numpy as np
from numpy.typing import ArrayLike

N_JOINTS = 2
N_INPUTS = 1 + 5 * N_JOINTS  # x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot]


def nn_input(e: ArrayLike, e_dot: ArrayLike, y_d: ArrayLike, y_d_dot: ArrayLike, y_d_ddot: ArrayLike) -> np.ndarray:
    """NN input vector x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot]^T of section 5 (shape (11,))."""
    return np.concatenate(((1.0,), e, e_dot, y_d, y_d_dot, y_d_ddot))


def sigmoid(a: np.ndarray) -> np.ndarray:
    """Activation function sigma(a) = 1 / (1 + exp(-a)) of section 2, elementwise, evaluated as
    (1 + tanh(a / 2)) / 2, which is the same function and cannot overflow for large |a|."""
    return 0.5 + 0.5 * np.tanh(0.5 * a)


def sigma_hat(s: np.ndarray) -> np.ndarray:
    """Bias-augmented hidden output [1; s] ((h+1)-vector) from the sigmoid outputs s."""
    return np.concatenate(((1.0,), s))


def sigma_hat_prime(s: np.ndarray) -> np.ndarray:
    """Jacobian d sigma_hat / d a ((h+1) x h): zero first row above diag(s (1 - s))."""
    h = s.shape[0]
    jac = np.zeros((h + 1, h))
    jac[1:, :] = np.diag(s * (1.0 - s))
    return jac


def network_output(W: np.ndarray, V: np.ndarray, x: np.ndarray) -> np.ndarray:
    """g(x) = W^T sigma_hat(V^T x) (section 2), shape (2,)."""
    return W.T @ sigma_hat(sigmoid(V.T @ x))


class WeightLayout:
    """Packing of the weight matrices W ((h+1) x 2) and V (11 x h) into one flat state vector."""

    def __init__(self, h: int) -> None:
        if int(h) != h or h < 1:
            raise ValueError(f"the number of hidden neurons h must be an integer >= 1, got {h!r}")
        self.h = int(h)
        self.w_shape = (self.h + 1, N_JOINTS)
        self.v_shape = (N_INPUTS, self.h)
        self.n_w = self.w_shape[0] * self.w_shape[1]
        self.n_states = self.n_w + self.v_shape[0] * self.v_shape[1]

    def unpack(self, z: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Views (W, V) into the flat state vector z (no copy)."""
        return z[:self.n_w].reshape(self.w_shape), z[self.n_w:].reshape(self.v_shape)

    def pack(self, W: ArrayLike, V: ArrayLike) -> np.ndarray:
        """Flat state vector [vec(W); vec(V)] from the two matrices."""
        return np.concatenate((np.ravel(W), np.ravel(V))).astype(float)

    def initial_state(self, seed: int = 0, init_scale: float = 0.0) -> np.ndarray:
        """Initial weights: zero (the paper, section 5) when init_scale == 0, otherwise independent
        uniform samples in [-init_scale, init_scale] from a generator seeded with ``seed``."""
        if init_scale < 0.0:
            raise ValueError(f"init_scale must be >= 0, got {init_scale!r}")
        if init_scale == 0.0:
            return np.zeros(self.n_states)
        rng = np.random.default_rng(int(seed))
        return rng.uniform(-init_scale, init_scale, self.n_states)

    def weight_norms(self, z: np.ndarray) -> Tuple[float, float]:
        """Frobenius norms (||W||_F, ||V||_F) of the weights stored in z."""
        return float(np.sqrt(z[:self.n_w] @ z[:self.n_w])), float(np.sqrt(z[self.n_w:] @ z[self.n_w:]))
