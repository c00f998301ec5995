"""FlexibleArm.fmu: the two-link flexible arm as an FMI 2.0 co-simulation slave.

Wraps ``arm_model.ArmModel`` (the dynamics) and ``integrator.Ros34pw2Integrator`` (the stiff-aware
integration over each communication step with the torque held). The outputs depend on the state only,
never directly on the torque input, so a master can close a loop through this FMU without an algebraic
loop. With the plant's C library the whole step runs in C (:mod:`.native_step`), which the FMU's loader
also calls directly; without it, in Python.

A step whose end state left the model's range (`ArmModel.divergence`) is discarded (fmi2Discard,
fmi3Discard), the state kept at the step's start; in FMI 3.0, when the host allowed early return,
the plant instead stops at the time inside the step where the arm reaches the limit
(:mod:`.divergence_time`), with its state and outputs there, and asks the host to end the run.
"""
from typing import Any, Callable, Dict, Optional, Tuple, Union

import numpy as np
from pythonfmu.enums import Fmi2Status

from ..base import FlexarmSlave
from ..base.fmi3_early_return import EarlyReturn
from .arm_model import MAX_MODES, NON_FINITE_STATE, ArmModel, ArmOutputs, ArmParameters, ratio_divergence
from .divergence_time import LOCATION_ACCURACY, last_valid_duration
from .integrator import NOT_FINITE, OK, STEP_UNDERFLOW, Ros34pw2Integrator, StepFailure
from .native_step import DIVERGED, PASSES_LIMIT, STATE_NOT_FINITE, PlantStep

_DEFAULTS = ArmParameters()
_PER_LINK = (
    # name, unit, description
    ("rho", "kg/m", "Linear mass density of link {i}"),
    ("l", "m", "Length of link {i}"),
    ("m", "kg", "Mass of link {i}"),
    ("m_h", "kg", "Mass of hub {i} (hub 2 sits at the tip of link 1)"),
    ("J_o", "kg.m2", "Inertia of link {i} about its hub"),
    ("J_h", "kg.m2", "Inertia of hub {i}, turning with link {i}"),
    ("EI", "N.m2", "Flexural rigidity of link {i}"),
    ("joint_friction", "N.m.s/rad", "Viscous friction at joint {i}"),
)


class FlexibleArm(FlexarmSlave):
    description = ("Planar two-link flexible arm in the horizontal plane: assumed-modes Lagrangian model "
                   "(De Luca and Siciliano) with clamped-mass modes, exact kinetic energy, payload and "
                   "structural damping D = c sqrt(K); output y = theta + alpha d / l")
    default_experiment = dict(start_time=0.0, stop_time=20.0, step_size=1e-3)
    might_return_early = True   # FMI 3.0: at the time of divergence, where the host allows it

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        declare = self.declare
        for name, unit, text in _PER_LINK:
            declare(name, "parameter", shape=(2,), unit=unit, start=getattr(_DEFAULTS, name), min=0.0,
                    description=text)
        declare("m_p", "parameter", unit="kg", start=_DEFAULTS.m_p, min=0.0, description="Payload mass")
        declare("J_p", "parameter", unit="kg.m2", start=_DEFAULTS.J_p, min=0.0, description="Payload inertia")
        declare("J_s2", "parameter", unit="kg.m2", start=_DEFAULTS.J_s2, min=0.0,
                description="Part of motor 2's inertia fixed to the tip of link 1 (stator)")
        declare("damping", "parameter", unit="1", start=_DEFAULTS.damping, min=0.0,
                description="Structural damping factor c in D = c sqrt(K)")
        declare("N", "parameter", kind=int, shape=(2,), start=2, min=1, max=MAX_MODES,
                description="Number of assumed modes of link {i}")
        declare("alpha", "parameter", unit="1", start=1.0, min=0.0, max=1.0,
                description="Output redefinition factor: y = theta + alpha d / l (0 joint, 1 tip)")
        declare("theta0", "parameter", shape=(2,), unit="rad", start=0.0, description="Initial angle of joint {i}")
        declare("theta_dot0", "parameter", shape=(2,), unit="rad/s", start=0.0,
                description="Initial rate of joint {i}")
        declare("delta0", "parameter", shape=(2, MAX_MODES), unit="m", start=0.0,
                description="Initial coordinate of mode {j} of link {i} (ignored beyond N[{i}])")
        declare("delta_dot0", "parameter", shape=(2, MAX_MODES), unit="m/s", start=0.0,
                description="Initial rate of mode {j} of link {i} (ignored beyond N[{i}])")
        declare("deflection_ratio_limit", "parameter", unit="1", start=0.1, min=0.0,
                description="Bound on |d_i| / l_i of the small-deflection model; passing it logs a warning once")
        declare("divergence_ratio", "parameter", unit="1", start=1.0, min=0.0,
                description="|d_i| / l_i beyond which the state is declared diverged (doStep returns fmi2Discard)")
        declare("rtol", "parameter", unit="1", start=1e-4, min=1e-12, max=1e-2,
                description="Relative tolerance of the internal integrator")
        declare("atol", "parameter", unit="1", start=1e-7, min=1e-15, max=1e-2,
                description="Absolute tolerance of the internal integrator (rad, m and their rates)")
        declare("f", "calculatedParameter", shape=(2, MAX_MODES), unit="Hz",
                description="Natural frequency of clamped-mass mode {j} of link {i} (0 beyond N[{i}])")
        declare("tau", "input", shape=(2,), unit="N.m", start=0.0, description="Torque at joint {i}")
        declare("theta", "output", shape=(2,), unit="rad", description="Angle of joint {i}")
        declare("theta_dot", "output", shape=(2,), unit="rad/s", description="Rate of joint {i}")
        declare("delta", "output", shape=(2, MAX_MODES), unit="m",
                description="Coordinate of mode {j} of link {i} (0 beyond N[{i}])")
        declare("delta_dot", "output", shape=(2, MAX_MODES), unit="m/s",
                description="Rate of mode {j} of link {i} (0 beyond N[{i}])")
        declare("d", "output", shape=(2,), unit="m", description="Tip deflection of link {i}")
        declare("y", "output", shape=(2,), unit="rad", description="Redefined output theta + alpha d / l of link {i}")
        declare("y_dot", "output", shape=(2,), unit="rad/s", description="Rate of the redefined output of link {i}")
        declare("y_tip", "output", shape=(2,), unit="rad", description="Tip angle theta + d / l of link {i} (alpha = 1)")
        declare("tip_x", "output", unit="m", description="x coordinate of the tip of link 2")
        declare("tip_y", "output", unit="m", description="y coordinate of the tip of link 2")
        declare("deflection_ratio", "output", shape=(2,), unit="1", description="|d| / l of link {i}")
        declare("energy", "output", unit="J", getter=self._energy_at,
                description="Kinetic plus elastic energy of the arm")
        # the state [q, qdot] (its first 2 n_q entries) and the integrator's control vector, kept in
        # the buffer: the FMU state saves them with the variables, the C step works on them in place
        self.declare_internal("x_all", (2 * (2 + 2 * MAX_MODES),))
        self.declare_internal("control", (4,))
        self.declare_internal("initialized", (1,))  # 1 once on_initialize made the model and the state
        self.model: Optional[ArmModel] = None
        self.integrator: Optional[Ros34pw2Integrator] = None
        self._built_for: Optional[bytes] = None   # parameter_key() of the model and integrator
        self.x: Optional[np.ndarray] = None       # view of the state in x_all
        self.native: Optional[PlantStep] = None   # the step in C, with the plant's library
        self._energy: Optional[float] = None      # of the state x, computed when first read (Python step)

    def _parameters(self) -> ArmParameters:
        values = {name: tuple(float(v) for v in getattr(self, name)) for name, _, _ in _PER_LINK}
        return ArmParameters(m_p=self.m_p, J_p=self.J_p, J_s2=self.J_s2, damping=self.damping,
                             N=tuple(int(n) for n in self.N), **values)

    def _make_model(self) -> Tuple[ArmModel, Ros34pw2Integrator]:
        """The arm model and a fresh integrator for the current parameter values; the model takes about
        0.1 s to build and is kept while the parameters stay the same."""
        parameters = self._parameters()
        if self.model is None or self.model.params != parameters:
            try:
                self.model = ArmModel(parameters)
            except ValueError as error:
                self.reject(f"invalid plant parameters: {error}")
        self.integrator = Ros34pw2Integrator(self.model, rtol=self.rtol, atol=self.atol, control=self.control)
        self._built_for = self.parameter_key()
        self.x = self.x_all[:2 * self.model.n_q]
        self.native = PlantStep.create(self, self.model)
        if self.native is None:
            self.use_native(None)
        else:
            self.native.resync(self._deflection_warned)
            step, refresh = self.native.native_functions()
            self.use_native(step, refresh, computed=("energy",), restored=self.native.restored_function())
        return self.model, self.integrator

    def _running(self) -> Tuple[ArmModel, Ros34pw2Integrator, np.ndarray]:
        """The model, integrator and state once `on_initialize` (or a restored state) made them."""
        assert self.model is not None and self.integrator is not None and self.x is not None, \
            "the plant steps only after initialization"
        return self.model, self.integrator, self.x

    def on_initialize(self) -> None:
        model, _ = self._make_model()
        x = self._running()[2]
        x[:] = model.initial_state(self.theta0, self.theta_dot0, self.delta0, self.delta_dot0)
        self.initialized[0] = 1.0
        self.f = np.zeros((2, MAX_MODES))
        for i, freq in enumerate(model.frequencies_hz):
            self.f[i, :len(freq)] = freq
        if self.native is not None:
            self.native.publish()
        else:
            self._publish(model.outputs(x, self.alpha))

    def advance(self, t: float, h: float) -> Union[bool, EarlyReturn]:
        native = self.native
        if native is None:
            return self._advance_in_python(t, h)
        status = native.step(h)
        if status in (STEP_UNDERFLOW, NOT_FINITE):
            return self._integration_failed(t, h, native.failure(status))
        if status in (STATE_NOT_FINITE, DIVERGED):
            reason = ratio_divergence(native.ratio_new, self.divergence_ratio) if status == DIVERGED else None
            return self._diverged(t, h, reason or NON_FINITE_STATE, lambda s: native.step(s) in (OK, PASSES_LIMIT),
                                  lambda s: self._take_native(t, s))
        native.commit()
        if status == PASSES_LIMIT:
            self._warn_deflection(t + h, self.deflection_ratio)
        return True

    def _advance_in_python(self, t: float, h: float) -> Union[bool, EarlyReturn]:
        """`advance` without the plant's library: the same step in Python and numpy."""
        model, integrator, x = self._running()
        start_control = self.control.copy()
        try:
            x_new = integrator.advance(x, self.tau, h)
        except StepFailure as failure:
            self.control[:] = start_control      # a step not taken leaves the integrator as it was
            return self._integration_failed(t, h, str(failure))
        reason = model.divergence(x_new, self.divergence_ratio)
        if reason is not None:
            def take(duration: float) -> None:
                located = self._valid_in_python(duration, start_control)
                assert located is not None, "the located step was found valid before"
                self._take_in_python(located, t + duration)
            outcome = self._diverged(t, h, reason, lambda s: self._valid_in_python(s, start_control) is not None,
                                     take)
            if outcome is False:
                self.control[:] = start_control
            return outcome
        self._take_in_python(x_new, t + h)
        return True

    def _valid_in_python(self, duration: float, control: np.ndarray) -> Optional[np.ndarray]:
        """The state after `duration` from the current one, the integrator starting from `control`,
        if it is in the model's range, else None (the state is kept; the control vector advances)."""
        model, integrator, x = self._running()
        self.control[:] = control
        try:
            x_new = integrator.advance(x, self.tau, duration)
        except StepFailure:
            return None
        return x_new if model.divergence(x_new, self.divergence_ratio) is None else None

    def _take_in_python(self, x_new: np.ndarray, t_new: float) -> None:
        """`x_new`, the state at t_new, becomes the state; its outputs are published."""
        model, _, x = self._running()
        out = model.outputs(x_new, self.alpha)
        x[:] = x_new
        self._publish(out)
        if np.any(out.deflection_ratio > self.deflection_ratio_limit):
            self._warn_deflection(t_new, out.deflection_ratio)

    def _take_native(self, t: float, duration: float) -> None:
        """The C step of `duration` from t, found valid before, becomes the state."""
        assert self.native is not None
        status = self.native.step(duration)
        self.native.commit()
        if status == PASSES_LIMIT:
            self._warn_deflection(t + duration, self.deflection_ratio)

    def _integration_failed(self, t: float, h: float, why: str) -> bool:
        self.log(f"integration failed in [{t:.6g}, {t + h:.6g}] s: {why}; state kept at t = {t:.6g} s",
                 Fmi2Status.discard)
        return False

    def _diverged(self, t: float, h: float, reason: str, valid: Callable[[float], bool],
                  take: Callable[[float], None]) -> Union[bool, EarlyReturn]:
        """The step from t by h ends diverged for `reason`: discard it (state kept at t) or, where the
        host allowed early return, stop at the time the arm reaches the limit (:mod:`.divergence_time`).
        `valid(s)`: whether the state after a step of duration s from t is in the model's range
        (nothing taken); `take(s)`: that state becomes the state."""
        if not self.early_return_allowed():
            self.log(f"diverged at t = {t + h:.6g} s: {reason}; state kept at t = {t:.6g} s", Fmi2Status.discard)
            return False
        duration = last_valid_duration(valid, h)
        if duration == 0.0:     # no progress to report: the step is discarded, as without early return
            self.log(f"diverged within {LOCATION_ACCURACY:g} s of t = {t:.9g} s (at the step's end t = {t + h:.6g} s "
                     f"{reason}); state kept at t = {t:.9g} s", Fmi2Status.discard)
            return False
        stop = t + duration
        take(duration)
        self.log(f"diverged at t = {stop:.9g} s (located to {LOCATION_ACCURACY:g} s; at the step's end "
                 f"t = {t + h:.6g} s {reason}); returned early with the state at t = {stop:.9g} s and asks "
                 "to end the simulation", Fmi2Status.warning)
        return EarlyReturn(stop)

    @property
    def _deflection_warned(self) -> bool:
        return "small-deflection" in self._warned

    def _warn_deflection(self, t: float, ratio: np.ndarray) -> None:
        """The warning, once, that at time t a deflection ratio passed deflection_ratio_limit."""
        i = int(np.argmax(ratio))
        self.warn_once("small-deflection", f"t = {t:.6g} s: |d[{i + 1}]| / l[{i + 1}] = {ratio[i]:.3g} "
                       f"passed deflection_ratio_limit = {self.deflection_ratio_limit:g}; the "
                       "small-deflection model is no longer valid")
        if self.native is not None:
            self.native.resync(self._deflection_warned)

    def _energy_at(self, index: Tuple[int, ...]) -> float:
        if self.native is not None:
            self.native.refresh()
            return self.energy
        if self._energy is None and self.model is not None and self.x is not None:
            self._energy = self.model.energy(self.x)
        return self._energy or 0.0

    def _publish(self, out: ArmOutputs) -> None:
        """Copy the outputs of a state (``out`` = model.outputs(x)) into the FMU variables."""
        self._energy = None
        self.theta, self.theta_dot = out.theta, out.theta_dot
        self.delta, self.delta_dot = out.delta, out.delta_dot
        self.d, self.y, self.y_dot, self.y_tip = out.d, out.y, out.y_dot, out.y_tip
        self.tip_x, self.tip_y = out.tip_x, out.tip_y
        self.deflection_ratio = out.deflection_ratio

    # ---- FMU state: x_all and control are in the buffer; the model follows the restored parameters --
    def restore_internal_state(self, state: Dict[str, np.ndarray]) -> None:
        """The model and integrator are kept when the restored parameters are those they were built
        for (a master rolling back to its own earlier state), else built for the restored ones."""
        self._energy = None
        if not self.initialized[0]:
            self.integrator = self.x = self._built_for = self.native = None
            self.use_native(None)
            return
        if self.integrator is None or self._built_for != self.parameter_key():
            control = self.control.copy()
            self._make_model()
            self.control[:] = control   # the restored control vector, in the integrator's (the buffer)
        if self.native is not None:
            self.native.resync(self._deflection_warned)
