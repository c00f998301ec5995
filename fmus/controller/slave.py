"""Co-simulation slaves of the two NN tip controllers.

Both read the arm's redefined tip angles y and rates y_dot and the desired trajectory, and output the
joint torques. The torque has direct feedthrough: it is computed whenever it is read, from the
weights at the current communication point and the inputs as currently set. The weights are the
controller's continuous states; ``fmi2DoStep`` integrates their tuning ODE over the step with the
inputs held at the values set before the call (see :mod:`.integrator`). With the controller's library the
whole step and the torque run in C (:mod:`.native_step`), which the FMU's loader also calls directly;
without it, in the plain-Python twins.
"""

from typing import Any, Dict, Optional, Tuple

import numpy as np
from pythonfmu.enums import Fmi2Status

from ..base import FlexarmSlave
from .integrator import DEFAULT_MAX_SUBSTEP, integrate_weights
from .laws import LewisLaw, NNTuningLaw, ProposedLaw
from .native_step import COMPUTED, OK, ControllerStep

_INPUTS = ("y", "y_dot", "y_d", "y_d_dot", "y_d_ddot")


class _NNControllerSlave(FlexarmSlave):
    """Variables and stepping common to both controllers; subclasses declare their gains and build
    their law in `make_law`."""

    default_experiment = dict(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.declare("y", "input", shape=(2,), unit="rad", start=0.0,
                     description="Redefined tip angle y = theta + alpha d / l of link {i} (measured)")
        self.declare("y_dot", "input", shape=(2,), unit="rad/s", start=0.0,
                     description="Rate of the redefined tip angle of link {i} (measured)")
        self.declare("y_d", "input", shape=(2,), unit="rad", start=0.0,
                     description="Desired tip angle of link {i}")
        self.declare("y_d_dot", "input", shape=(2,), unit="rad/s", start=0.0,
                     description="Desired tip angular rate of link {i}")
        self.declare("y_d_ddot", "input", shape=(2,), unit="rad/s2", start=0.0,
                     description="Desired tip angular acceleration of link {i}")
        self.declare_gains()
        self.declare("h", "parameter", kind=int, start=5, min=1,
                     description="Number of hidden neurons of the NN (paper: 5)")
        self.declare("tau_max", "parameter", unit="N.m", start=0.0, min=0.0,
                     description="Limit of each torque, |tau_i| <= tau_max; 0 means no limit (not in the paper)")
        self.declare("seed", "parameter", kind=int, start=0, min=0,
                     description="Seed of the random initial weights (used when init_scale > 0)")
        self.declare("init_scale", "parameter", unit="1", start=0.0, min=0.0,
                     description="Initial weights uniform in [-init_scale, init_scale]; 0 gives the "
                                 "paper's zero initial weights")
        self.declare("max_substep", "parameter", unit="s", start=DEFAULT_MAX_SUBSTEP, min=1e-9,
                     description="Longest RK4 substep of the weight tuning ODE within a communication step "
                                 "(shorter substeps are taken when the learning dynamics are faster)")
        self.declare("tau", "output", shape=(2,), unit="N.m", depends_on=_INPUTS, getter=self._torque_at,
                     description="Control torque at joint {i}")
        self.declare("e", "output", shape=(2,), unit="rad", depends_on=("y", "y_d"), getter=self._error_at,
                     description="Tip tracking error e = y_d - y of link {i} (eq. 6)")
        self.declare("W_norm", "output", unit="1",
                     description="Frobenius norm of the hidden-to-output weights W")
        self.declare("V_norm", "output", unit="1",
                     description="Frobenius norm of the input-to-hidden weights V")
        self.law: Optional[NNTuningLaw] = None
        #: The step and the torque in C for the law and weights in use, when the controller library exists.
        self.native: Optional[ControllerStep] = None
        self.weights: Optional[np.ndarray] = None
        self._built_for: Optional[bytes] = None   # parameter_key() of the law in use
        self._torque_key: Optional[bytes] = None
        self._torque: Optional[np.ndarray] = None

    def declare_gains(self) -> None:
        """Declare the controller's gain parameters."""
        raise NotImplementedError

    def make_law(self) -> NNTuningLaw:
        """The tuning law built from the current parameter values (ValueError if they are invalid)."""
        raise NotImplementedError

    def _law_and_weights(self) -> Tuple[NNTuningLaw, np.ndarray]:
        """The law and weights in use; before initialization, those the current parameters give."""
        if self.law is not None and self.weights is not None:
            return self.law, self.weights
        try:
            law = self.make_law()
        except ValueError as error:
            self.reject(f"{type(self).__name__}: {error}")
        return law, law.initial_state()

    def _controller_inputs(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(e, e_dot, y_d, y_d_dot, y_d_ddot) from the current inputs (eq. 6, 7)."""
        return (self.y_d - self.y, self.y_d_dot - self.y_dot, self.y_d.copy(), self.y_d_dot.copy(),
                self.y_d_ddot.copy())

    def _torque_at(self, index: Tuple[int, ...]) -> float:
        """Element of the torque for the current inputs and weights: in C into the output (as the FMU's
        loader computes it), else in Python, both elements at once, kept until an input or the weights
        change (a host reads them one by one)."""
        law, weights = self._law_and_weights()
        if self.law is None:                 # before initialization the parameters may still change
            return law.torque(weights, *self._controller_inputs())[index]
        if self.native is not None:
            self.native.refresh()
            return self.tau[index]
        key = np.concatenate((self.y, self.y_dot, self.y_d, self.y_d_dot, self.y_d_ddot, weights)).tobytes()
        torque = self._torque
        if key != self._torque_key or torque is None:
            torque = law.torque(weights, *self._controller_inputs())
            self._torque_key, self._torque = key, torque
        return torque[index]

    def _error_at(self, index: Tuple[int, ...]) -> float:
        return self.y_d[index] - self.y[index]

    def _use_law(self, law: Optional[NNTuningLaw], weights: Optional[np.ndarray] = None) -> None:
        """Make `law` (None: no law yet) and the weight vector `weights` the ones in use, stepped in C
        (by the slave and by the FMU's loader) when the library exists."""
        self.law, self.weights, self._torque_key = law, weights, None
        self._built_for = None if law is None else self.parameter_key()
        self.native = None if law is None or weights is None else ControllerStep.create(self, law, weights)
        if self.native is None:
            self.use_native(None)
        else:
            step, refresh = self.native.native_functions()
            self.use_native(step, refresh, computed=COMPUTED, changed=dict(weights=self.native.weights))

    def on_initialize(self) -> None:
        self._use_law(None)  # built afresh: on_initialize runs again when parameters change
        self._use_law(*self._law_and_weights())
        self._publish_norms()

    def _publish_norms(self) -> None:
        """The outputs W_norm and V_norm of the weights in use."""
        if self.native is not None:
            self.native.publish()
        else:
            law, weights = self._law_and_weights()
            self.W_norm, self.V_norm = law.weight_norms(weights)

    def advance(self, t: float, h: float) -> bool:
        native = self.native
        if native is not None:
            if native.step(h) != OK:
                return self._diverged(t)
            native.commit()
            return True
        law, weights = self._law_and_weights()
        stepped = integrate_weights(law, weights, h, self._controller_inputs(), self.max_substep)
        if stepped is None:
            return self._diverged(t)
        self.weights = stepped
        self._publish_norms()
        return True

    def _diverged(self, t: float) -> bool:
        self.log(f"{type(self).__name__}: the NN weights diverged in the step from t = {t!r} s "
                 f"(step discarded, weights kept at t = {t!r} s)", Fmi2Status.discard)
        return False

    # ---- FMU state: the weight vector (the law holds nothing but the parameters) -----------------------
    def internal_state(self) -> Dict[str, Any]:
        return {} if self.law is None else dict(weights=self.weights)

    def restore_internal_state(self, state: Dict[str, Any]) -> None:
        """The law (and its C step) is kept when the restored parameters are those it was built for (a
        master rolling back to its own earlier state), the weights restored into its weight vector;
        else both are built for the restored parameters."""
        if not state:
            self._use_law(None)
            return
        weights = np.array(state["weights"], dtype=float)
        if (self.law is not None and self.weights is not None and self._built_for == self.parameter_key()
                and self.weights.shape == weights.shape):
            self.weights[:] = weights
            self._torque_key = None
            return
        self._use_law(None)
        self._use_law(self._law_and_weights()[0], weights)


class NNTipController(_NNControllerSlave):
    """Proposed NN tip controller without filtered error (eq. 8-10)."""

    description = ("NN tip-position controller of a two-link flexible arm without filtered error "
                   "(Tang, Sun, Sun, Hu, IJCAS 2006, eq. 8-10): tau = W^T sigma(V^T x) + Kp sgn(e), "
                   "x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot]")

    def declare_gains(self) -> None:
        self.declare("Kp", "parameter", shape=(2,), unit="N.m", start=160.0, min=0.0,
                     description="Robust gain Kp of joint {i}, R = Kp sgn(e) (eq. 8; paper: 160)")
        self.declare("E", "parameter", unit="1", start=90.0, min=0.0,
                     description="Learning rate E of the hidden-to-output weights W (eq. 9; paper: 90)")
        self.declare("Q", "parameter", unit="1", start=90.0, min=0.0,
                     description="Learning rate Q of the input-to-hidden weights V (eq. 10; paper: 90)")
        self.declare("phi", "parameter", unit="rad", start=0.0, min=0.0,
                     description="Boundary layer: sgn(e) is replaced by sat(e / phi) when phi > 0; "
                                 "0 keeps the paper's sgn")

    def make_law(self) -> NNTuningLaw:
        return ProposedLaw(Kp=self.Kp, E=self.E, Q=self.Q, h=self.h, phi=self.phi, tau_max=self.tau_max,
                           seed=self.seed, init_scale=self.init_scale)


class LewisNNController(_NNControllerSlave):
    """Lewis's filtered-error NN controller extended to the flexible arm (eq. 11)."""

    description = ("Filtered-error NN tip-position controller of a two-link flexible arm after Lewis "
                   "(Tang, Sun, Sun, Hu, IJCAS 2006, eq. 11): tau = W^T sigma(V^T x) + Kv r - v, "
                   "r = e_dot + Lambda e")

    def declare_gains(self) -> None:
        self.declare("Kv", "parameter", shape=(2,), unit="N.m.s/rad", start=10.0, min=0.0,
                     description="Gain Kv of the filtered error at joint {i} (eq. 11; paper: 10)")
        self.declare("Lambda", "parameter", shape=(2,), unit="1/s", start=10.0, min=0.0,
                     description="Filter gain Lambda of joint {i}, r = e_dot + Lambda e (paper: 10)")
        self.declare("F", "parameter", unit="1", start=1000.0, min=0.0,
                     description="Learning rate F of the hidden-to-output weights W (paper: 1000)")
        self.declare("G", "parameter", unit="1", start=1000.0, min=0.0,
                     description="Learning rate G of the input-to-hidden weights V (paper: 1000)")
        self.declare("kappa", "parameter", unit="1", start=1.0, min=0.0,
                     description="Leakage factor k of the tuning laws, -k F ||r|| W and -k G ||r|| V (paper: 1)")
        self.declare("Kz", "parameter", unit="N.m.s/rad", start=0.1, min=0.0,
                     description="Robust gain Kz, v = -Kz (||Z||_F + Zm) r (paper: 0.1)")
        self.declare("Zm", "parameter", unit="1", start=1000.0, min=0.0,
                     description="Bound Zm of the ideal weights in the robust term (paper: 1000)")

    def make_law(self) -> NNTuningLaw:
        return LewisLaw(Kv=self.Kv, Lambda=self.Lambda, F=self.F, G=self.G, kappa=self.kappa, Kz=self.Kz,
                        Zm=self.Zm, h=self.h, tau_max=self.tau_max, seed=self.seed, init_scale=self.init_scale)
