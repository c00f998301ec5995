"""The loop of Fig. 1 as one ODE: plain plant, controller and trajectory objects, no FMI.

Configuration. The plain objects are built by the project's slave classes themselves, used as
Python objects (no FMU binary, no FMI calls through a library): each instance is created from
its class in `build.FMU_REGISTRY`, the scenario's values are set through the slave's validated
setters, and its initialization builds the arm model and initial state (`FlexibleArm.model`,
``.x``), the tuning law and initial weights (``.law``, ``.weights``) and the trajectory
(`TipTrajectory.trajectory`). The mapping of FMU parameter names onto the plain classes and
every default value thus exist once, in the slaves.

State s = [q, q_dot, z]: the arm's generalised coordinates and rates (eq. 1) and the controller's
flat weight vector (eq. 9-10 or the laws after eq. 11). With y = theta + alpha d / l linear in q,
y = C q and y_dot = C q_dot, where C is read off the plant's own output function.

Switching torque. The proposed law's robust term Kp sgn(e) (eq. 8) makes the right-hand side
discontinuous on the surfaces e_i = 0. It is treated as a Filippov system with a `Mode` per
joint: either the sign sigma_i = +-1 of the term is held (the right-hand side is then smooth
and e_i = 0 is an event), or the joint slides on e_i = 0, where the torque of joint i takes the
equivalent value that keeps the constrained output on the trajectory,

    d2 y_i / dt2 = y_d_ddot_i + 2 omega e_dot_i + omega^2 e_i       (omega = `SLIDING_OMEGA`),

the two last terms (Baumgarte stabilisation) pulling the numerical drift of e_i, e_dot_i back to
zero. The equivalent torque exists while it lies within the range the term can produce,
g_i - Kp_i <= tau_i <= g_i + Kp_i (g the network output, both ends limited to tau_max); leaving
that range is the event that ends the sliding. The engine (`monolithic`) decides the modes.

Compiled twin. When the closed-loop library of `native_loop` is available, a ClosedLoop evaluates its
right-hand side, its torques and its recorded signals in C (`ClosedLoop.compiled`), one call per
evaluation; the Python below is the twin it is tested against and the fallback without a C compiler.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from flexarm.fmus.base import FlexarmSlave, FmuInputError
from flexarm.orchestration.cosim.recorder import variable_name
from flexarm.orchestration.cosim.system import VariableRef
from flexarm.orchestration.engines import native_loop
from flexarm.orchestration.engines.scenarios import (
    CONTROLLER,
    PLANT,
    PLANT_MODEL,
    TRAJECTORY,
    TRAJECTORY_MODEL,
    Scenario,
)
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.build import FMU_REGISTRY

#: Rate (1/s) of the stabilisation of a sliding constraint (both poles of the drift at -omega).
SLIDING_OMEGA = 1.0e3
#: A sliding joint stays on its surface across a breakpoint while |e_i| (rad) and |e_dot_i| (rad/s)
#: stay within these (the drift the stabilisation allows is far smaller, a jump of the trajectory's
#: rate far larger).
SURFACE_TOLERANCE = 1e-6
SURFACE_RATE_TOLERANCE = 1e-3
N_JOINTS = 2


# ---- configuration through the slave classes ------------------------------------------------------------
def _slave_class(model: str):
    for name, module in FMU_REGISTRY:
        if name == model:
            return getattr(importlib.import_module(module), name)
    raise ConfigurationError(f"no slave class for model {model}")


def _parse(text: str, kind: type, ref: VariableRef):
    try:
        if kind is bool:
            lowered = str(text).strip().lower()
            if lowered not in ("true", "false", "1", "0"):
                raise ValueError
            return lowered in ("true", "1")
        number = float(text)
        return int(number) if kind is int and number.is_integer() else number
    except ValueError:
        raise ConfigurationError(f"bad value for {ref}: '{text}' is not a {kind.__name__}") from None


def configured_slaves(scenario: Scenario, start_time: float = 0.0) -> Dict[str, FlexarmSlave]:
    """The scenario's three instances as initialized slave objects, by instance name.

    Raises ConfigurationError for an unknown variable, a value a slave rejects, or a failed
    initialization (the messages the co-simulation gives for the same mistakes).
    """
    models = {TRAJECTORY: TRAJECTORY_MODEL, CONTROLLER: scenario.controller_model, PLANT: PLANT_MODEL}
    slaves = {name: _slave_class(model)(instance_name=name) for name, model in models.items()}
    for ref, text in scenario.values().items():
        slave = slaves.get(ref.instance)
        if slave is None:
            raise ConfigurationError(f"value for {ref}: unknown instance '{ref.instance}'")
        try:
            vr = slave.value_reference(ref.name)
        except KeyError:
            raise ConfigurationError(f"value for {ref}: {ref.instance} ({type(slave).__name__}) has no "
                                     f"variable '{ref.name}'") from None
        spec = slave.scalar_variables[vr]
        if spec.causality != "parameter":
            raise ConfigurationError(f"{ref} cannot be given a value: it is a {spec.causality}, not a parameter")
        setter = {float: slave.set_real, int: slave.set_integer, bool: slave.set_boolean}[spec.kind]
        try:
            setter([vr], [_parse(text, spec.kind, ref)])
        except FmuInputError as error:
            raise ConfigurationError(f"{ref.instance} rejected a start value: {error}") from None
    for name, slave in slaves.items():
        try:
            slave.setup_experiment(start_time)
            slave.enter_initialization_mode()
            slave.exit_initialization_mode()
        except FmuInputError as error:
            raise ConfigurationError(f"{name} failed to initialize: {error}") from None
    return slaves


# ---- the closed loop --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Mode:
    """Treatment of the switching term per joint: sign held (+1 / -1) or sliding on e_i = 0."""

    signs: Tuple[float, ...]
    sliding: Tuple[bool, ...]

    def with_sign(self, i: int, sign: float) -> "Mode":
        signs, sliding = list(self.signs), list(self.sliding)
        signs[i], sliding[i] = float(sign), False
        return Mode(tuple(signs), tuple(sliding))

    def with_sliding(self, i: int) -> "Mode":
        sliding = list(self.sliding)
        sliding[i] = True
        return Mode(self.signs, tuple(sliding))


#: No sign held and no joint sliding: the mode of a law without switching term, and the start from
#: which `ClosedLoop.initial_mode` derives the first mode of one with it.
SMOOTH = Mode((0.0,) * N_JOINTS, (False,) * N_JOINTS)


def output_matrix(model, alpha: float) -> np.ndarray:
    """C (2 x n_q) with y = C q: the plant's redefined output evaluated on the unit coordinates
    (y is linear in q, section 3)."""
    n = model.n_q
    unit = np.zeros(2 * n)
    columns = []
    for k in range(n):
        unit[k] = 1.0
        columns.append(model.outputs(unit, alpha).y)
        unit[k] = 0.0
    return np.column_stack(columns)


class ClosedLoop:
    """Right-hand side, switching functions and recorded outputs of the loop of Fig. 1; with `native`,
    evaluated by the compiled twin when it is available (see the module docstring)."""

    def __init__(self, slaves: Mapping[str, FlexarmSlave], native: bool = True):
        plant, controller, trajectory = slaves[PLANT], slaves[CONTROLLER], slaves[TRAJECTORY]
        self.slaves = slaves
        self.model = plant.model
        self.law = controller.law
        self.trajectory = trajectory.trajectory
        self.alpha = float(plant.alpha)
        self.divergence_ratio = float(plant.divergence_ratio)
        self.n_q = n = self.model.n_q
        self.n_x = 2 * n
        self.C = output_matrix(self.model, self.alpha)
        #: start time and state
        self.t0 = float(plant.time)
        self.s0 = np.concatenate([np.asarray(plant.x, float), np.asarray(controller.weights, float)])
        self.gains = self.law.switching_gains()
        self.switching = self.gains is not None and bool(np.any(self.gains > 0.0))
        self._columns = np.zeros((n, 1 + N_JOINTS))        # [f, B] of eq. 1, B = [I_2; 0]
        self._columns[:N_JOINTS, 1:] = np.eye(N_JOINTS)
        self._damping, self._stiffness = np.diag(self.model.D).copy(), np.diag(self.model.K).copy()
        self._desired_at: Tuple[Optional[float], Any] = (None, None)
        #: When set, the trajectory is evaluated at times >= left_limit as at its left limit there
        #: (the segment of an integration that ends where the trajectory's derivatives jump).
        self.left_limit: Optional[float] = None
        #: The C evaluation of this loop (`native_loop.CompiledLoop`), or None: the Python below.
        self.compiled = native_loop.compiled(self, SLIDING_OMEGA) if native else None

    # -- signals ---------------------------------------------------------------------------------
    def desired(self, t: float):
        """(y_d, y_d_dot, y_d_ddot) at t, or at the left limit (see `left_limit`)."""
        if self.left_limit is not None and t >= self.left_limit:
            t = np.nextafter(self.left_limit, -np.inf)
        if self._desired_at[0] != t:                 # the engine asks several times at one time
            self._desired_at = (t, self.trajectory.evaluate(t))
        return self._desired_at[1]

    def controller_inputs(self, t: float, s: np.ndarray):
        """(e, e_dot, y_d, y_d_dot, y_d_ddot) at time t and state s (eq. 6, 7)."""
        n = self.n_q
        y_d, y_d_dot, y_d_ddot = self.desired(t)
        return y_d - self.C @ s[:n], y_d_dot - self.C @ s[n:self.n_x], y_d, y_d_dot, y_d_ddot

    def errors(self, t: float, s: np.ndarray) -> np.ndarray:
        """e = y_d - y at (t, s)."""
        return self.desired(t)[0] - self.C @ s[:self.n_q]

    def initial_mode(self, t: float, s: np.ndarray) -> Mode:
        """Signs of the switching term just after t: sgn(e_i), or sgn(e_dot_i) where e_i = 0; a joint
        at rest on its surface slides when it can."""
        return self.reconcile(t, s, SMOOTH)

    def reconcile(self, t: float, s: np.ndarray, mode: Mode) -> Mode:
        """`mode` made consistent with the state at t, after a jump of the trajectory or its rates: a
        held sign that no longer matches e_i becomes sgn(e_i) (sgn(e_dot_i) where e_i = 0); a sliding
        joint whose e_i or e_dot_i jumped off zero (`SURFACE_TOLERANCE`) or whose equivalent torque
        is out of range leaves its surface."""
        if not self.switching:
            return mode
        e, e_dot = self.controller_inputs(t, s)[:2]
        for i in range(N_JOINTS):
            if mode.sliding[i]:
                if abs(e[i]) <= SURFACE_TOLERANCE and abs(e_dot[i]) <= SURFACE_RATE_TOLERANCE \
                        and self.sliding_margins(t, s, mode)[i] >= 0.0:
                    continue
                mode = mode.with_sign(i, 0.0)
            if mode.signs[i] * e[i] > 0.0:
                continue
            sign = np.sign(e[i]) or np.sign(e_dot[i])
            if sign == 0.0:
                trial = mode.with_sliding(i)
                if self.sliding_margins(t, s, trial)[i] >= 0.0:
                    mode = trial
                    continue
                sign = self.switched_sign(t, s, trial, i) or 1.0
            mode = mode.with_sign(i, sign)
        return mode

    def switched_sign(self, t: float, s: np.ndarray, mode: Mode, i: int) -> float:
        """Sign of the switching term's share of joint i's torque under `mode` (for a sliding joint,
        the side of the range its equivalent torque is on)."""
        return float(np.sign(self._equivalent(t, s, mode)[2][i]))

    # -- dynamics --------------------------------------------------------------------------------
    def _equivalent(self, t: float, s: np.ndarray, mode: Mode):
        """(tau, q_ddot, tau - g, dz) under `mode`: torques, accelerations, the part of the torque
        due to the switching term and the weight derivative."""
        if self.compiled is not None:
            return self.compiled.equivalent(t, s, mode, self.left_limit)
        n = self.n_q
        q, qd, z = s[:n], s[n:self.n_x], s[self.n_x:]
        e, e_dot, y_d, y_d_dot, y_d_ddot = self.controller_inputs(t, s)
        g, dz = self.law.network_and_derivative(z, e, e_dot, y_d, y_d_dot, y_d_ddot)
        tau = self.law.limited(g + self.gains * np.asarray(mode.signs))
        if not any(mode.sliding):
            return tau, self.model.acceleration(q, qd, tau), tau - g, dz
        # eq. 1: M q_ddot = B tau + f, f = -C(q, q_dot) q_dot - D q_dot - K q, so q_ddot = a0 + M^-1 B tau
        # and d2y/dt2 = C q_ddot = P tau + r, P = C M^-1 B, r = C a0
        M, bias = self.model.mass_and_bias(q, qd)
        columns = self._columns
        columns[:, 0] = -bias - self._damping * qd - self._stiffness * q
        solved = np.linalg.solve(M, columns)
        a0, Minv_B = solved[:, 0], solved[:, 1:]
        P, r = self.C @ Minv_B, self.C @ a0
        target = y_d_ddot + 2.0 * SLIDING_OMEGA * e_dot + SLIDING_OMEGA ** 2 * e
        if mode.sliding[0] and mode.sliding[1]:
            tau = np.linalg.solve(P, target - r)
        else:
            i = 0 if mode.sliding[0] else 1
            j = 1 - i
            tau = tau.copy()
            tau[i] = (target[i] - r[i] - P[i, j] * tau[j]) / P[i, i]
        return tau, a0 + Minv_B @ tau, tau - g, dz

    def derivative(self, t: float, s: np.ndarray, mode: Mode = SMOOTH) -> np.ndarray:
        """ds/dt under `mode` (ignored when the torque has no switching term)."""
        if self.compiled is not None:
            return self.compiled.derivative(t, s, mode, self.left_limit)
        n, n_x = self.n_q, self.n_x
        q, qd, z = s[:n], s[n:n_x], s[n_x:]
        out = np.empty_like(s)
        out[:n] = qd
        if self.switching:
            _, out[n:n_x], _, out[n_x:] = self._equivalent(t, s, mode)
        else:
            tau, out[n_x:] = self.law.torque_and_derivative(z, *self.controller_inputs(t, s))
            out[n:n_x] = self.model.acceleration(q, qd, tau)
        return out

    def torque(self, t: float, s: np.ndarray, mode: Mode = SMOOTH) -> np.ndarray:
        if self.switching or self.compiled is not None:
            return self._equivalent(t, s, mode)[0]
        return self.law.torque(s[self.n_x:], *self.controller_inputs(t, s))

    # -- switching functions ------------------------------------------------------------------------
    def sliding_margins(self, t: float, s: np.ndarray, mode: Mode) -> np.ndarray:
        """Per joint: for a sliding joint, how far its equivalent torque lies inside the range the
        switching term can produce (< 0: outside); +inf for the others."""
        tau, _, switched, _ = self._equivalent(t, s, mode)
        g = tau - switched
        low, high = self.law.limited(g - self.gains), self.law.limited(g + self.gains)
        return np.where(mode.sliding, np.minimum(tau - low, high - tau), np.inf)

    def switching_functions(self, t: float, s: np.ndarray, mode: Mode) -> np.ndarray:
        """Functions that are >= 0 while `mode` holds: sigma_i e_i for a held sign, the sliding
        margin for a sliding joint."""
        values = np.asarray(mode.signs) * self.errors(t, s)
        if any(mode.sliding):
            values = np.where(mode.sliding, self.sliding_margins(t, s, mode), values)
        return values

    def project_on_surface(self, t: float, s: np.ndarray, mode: Mode) -> np.ndarray:
        """The state with the rates of the sliding joints' outputs set to the trajectory's,
        e_dot_S = 0, by the smallest change of q_dot in the metric of M (the velocity jump of a
        plastic impact on the surfaces; its size is that of e_dot_S, small at the end of a
        chattering that accumulates)."""
        n, S = self.n_q, np.flatnonzero(mode.sliding)
        q, qd = s[:n], s[n:self.n_x]
        e_dot = self.controller_inputs(t, s)[1]
        CS = self.C[S]
        Minv_Ct = np.linalg.solve(self.model.mass_and_bias(q, qd)[0], CS.T)
        out = s.copy()
        out[n:self.n_x] = qd + Minv_Ct @ np.linalg.solve(CS @ Minv_Ct, e_dot[S])
        return out

    # -- checks and records ----------------------------------------------------------------------------
    def divergence(self, s: np.ndarray) -> Optional[str]:
        """Why state s has left the sane range of the plant (non-finite, or a tip deflection ratio
        |d_i| / l_i above the plant's divergence_ratio), or None."""
        if not np.all(np.isfinite(s)):
            return "the state became non-finite"
        return self.model.divergence(s[:self.n_x], self.divergence_ratio)

    def recorder(self, columns: Sequence[str]) -> Callable[[float, np.ndarray, Mode], List[float]]:
        """A function (t, s, mode) -> the values of `columns` (the co-simulation's column names).

        Outputs of the trajectory, the controller (tau, e, W_norm, V_norm) and the plant (the
        fields of ``ArmModel.outputs`` and the energy) are computed from the state; parameters and
        calculated parameters are read once from the configured slaves. Raises ConfigurationError
        for a column this engine cannot compute. With the compiled twin, the function is a
        `native_loop.CompiledRecorder`, which also turns the rows of the C loop into values.
        """
        constants: Dict[int, float] = {}
        signals: List[Tuple[int, str, str, Tuple[int, ...]]] = []      # (column, instance, base, index)
        for k, column in enumerate(columns):
            instance, _, name = column.partition(".")
            try:
                slave = self.slaves[instance]
                vr = slave.value_reference(variable_name(name))
            except KeyError:
                raise ConfigurationError(f"the monolithic engine cannot record {column}") from None
            spec = slave.scalar_variables[vr]
            if spec.causality in ("parameter", "calculatedParameter"):
                constants[k] = float(slave.get_real([vr])[0])
            else:
                signals.append((k, instance, spec.base, spec.index))
        available = self._signals(self.t0, self.s0, SMOOTH)
        for k, instance, base, _ in signals:
            if base not in available[instance]:
                raise ConfigurationError(f"the monolithic engine cannot record {columns[k]}")
        if self.compiled is not None:
            return self.compiled.recorder(len(columns), constants, signals)

        def record(t: float, s: np.ndarray, mode: Mode) -> List[float]:
            values = [0.0] * len(columns)
            for k, value in constants.items():
                values[k] = value
            now = self._signals(t, s, mode)
            for k, instance, base, index in signals:
                values[k] = float(np.asarray(now[instance][base])[index])
            return values
        return record

    def _signals(self, t: float, s: np.ndarray, mode: Mode) -> Dict[str, Dict[str, object]]:
        """Every output of the three instances at (t, s), by instance and variable base name."""
        x, z = s[:self.n_x], s[self.n_x:]
        y_d, y_d_dot, y_d_ddot = self.trajectory.evaluate(t)
        plant = vars(self.model.outputs(x, self.alpha)).copy()
        plant["energy"] = self.model.energy(x)
        w_norm, v_norm = self.law.weight_norms(z)
        controller = {"tau": self.torque(t, s, mode), "e": y_d - plant["y"], "W_norm": w_norm, "V_norm": v_norm}
        return {TRAJECTORY: {"y_d": y_d, "y_d_dot": y_d_dot, "y_d_ddot": y_d_ddot},
                CONTROLLER: controller, PLANT: plant}
