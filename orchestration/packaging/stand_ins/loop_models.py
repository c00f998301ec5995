"""Small stand-ins for the paper's three units, built into FMUs to test and benchmark the master.

They have the variable names, units and direct-feedthrough structure the paper's loop uses, with
trivial dynamics, so the master can be tested quickly and independently of the real models, and
its own cost per step measured against FMUs that cost almost nothing:

* FakeTrajectory: y_d = sin(t + phase_i) and its derivatives;
* FakeController: PID on the tracking error, tau = Kp e + Kd e_dot + Ki z with z' = e, where z is
  integrated over a step with e held at its value when the step starts (so Jacobi and
  Gauss-Seidel differ by O(h)); W_norm = |z_1| + |z_2|, V_norm = 0;
* FakeArm: per link a damped inertia, J theta'' = tau - b theta' (b = parameter damping),
  integrated exactly for a torque held over the step; y = y_tip = theta, no flexible modes.
  Test hooks: parameter fail_time (fmi2Error from the first step starting at or after it),
  diverge_time (fmi2Discard likewise) and max_step (fmi2Discard for any longer step, as from an
  FMU whose integrator cannot take it);
* FeedthroughArm: FakeArm whose y depends directly on tau (closes an algebraic loop);
* ForceArm: FakeArm with the torque input in N instead of N.m (unit mismatch).

An FMU source, not a module of this package: `packaging.stand_ins` copies it into the FMU's
copy of the ``fmus`` package, next to its ``base`` package, hence the relative import.
"""
import math

import numpy as np

from .base import FlexarmSlave

_CONTROLLER_INPUTS = ("y", "y_dot", "y_d", "y_d_dot", "y_d_ddot")
NEVER = 1e9   # s, default of the failure hooks


class FakeTrajectory(FlexarmSlave):
    description = "Test stand-in of TipTrajectory: y_d = sin(t + phase)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("phase", "parameter", shape=(2,), unit="rad", start=(0.0, 0.5 * math.pi),
                     description="Phase of link {i}")
        self.declare("y_d", "output", shape=(2,), unit="rad", getter=lambda i: math.sin(self._arg(i)),
                     description="Desired angle of link {i}")
        self.declare("y_d_dot", "output", shape=(2,), unit="rad/s", getter=lambda i: math.cos(self._arg(i)),
                     description="Desired rate of link {i}")
        self.declare("y_d_ddot", "output", shape=(2,), unit="rad/s2", getter=lambda i: -math.sin(self._arg(i)),
                     description="Desired acceleration of link {i}")

    def _arg(self, index):
        return self.time + self.phase[index]

    def advance(self, t, h):
        return True


class FakeController(FlexarmSlave):
    description = "Test stand-in of the NN controllers: a PID on the tracking error"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, unit in (("y", "rad"), ("y_dot", "rad/s"), ("y_d", "rad"), ("y_d_dot", "rad/s"),
                           ("y_d_ddot", "rad/s2")):
            self.declare(name, "input", shape=(2,), unit=unit, start=0.0, description=f"{name} of link {{i}}")
        self.declare("Kp", "parameter", unit="N.m", start=20.0, min=0.0, description="Proportional gain")
        self.declare("Kd", "parameter", unit="N.m.s/rad", start=4.0, min=0.0, description="Derivative gain")
        self.declare("Ki", "parameter", unit="N.m/s", start=10.0, min=0.0, description="Integral gain")
        self.declare("z", "local", shape=(2,), unit="rad.s", description="Integral of the error of link {i}")
        self.declare("tau", "output", shape=(2,), unit="N.m", depends_on=_CONTROLLER_INPUTS,
                     getter=self._tau_at, description="Torque at joint {i}")
        self.declare("e", "output", shape=(2,), unit="rad", depends_on=("y", "y_d"),
                     getter=lambda i: self.y_d[i] - self.y[i], description="Tracking error of link {i}")
        self.declare("W_norm", "output", unit="1", getter=lambda i: float(np.abs(self.z).sum()),
                     description="Stand-in weight norm")
        self.declare("V_norm", "output", unit="1", description="Stand-in weight norm")

    def _tau_at(self, index):
        e = self.y_d[index] - self.y[index]
        e_dot = self.y_d_dot[index] - self.y_dot[index]
        return self.Kp * e + self.Kd * e_dot + self.Ki * self.z[index]

    def advance(self, t, h):
        self.z = self.z + h * (self.y_d - self.y)
        return True


class FakeArm(FlexarmSlave):
    description = "Test stand-in of FlexibleArm: two damped inertias"
    TORQUE_UNIT = "N.m"
    FEEDTHROUGH = 0.0      # y = theta + FEEDTHROUGH * tau

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("tau", "input", shape=(2,), unit=self.TORQUE_UNIT, start=0.0, description="Torque at joint {i}")
        for name, unit, start in (("alpha", "1", 1.0), ("damping", "N.m.s/rad", 0.2), ("m_p", "kg", 0.0),
                                  ("J_p", "kg.m2", 0.0), ("deflection_ratio_limit", "1", 0.5),
                                  ("J", "kg.m2", 0.1), ("fail_time", "s", NEVER), ("diverge_time", "s", NEVER),
                                  ("max_step", "s", NEVER)):
            self.declare(name, "parameter", unit=unit, start=start, min=0.0, description=f"Parameter {name}")
        self.declare("theta", "output", shape=(2,), unit="rad", description="Joint angle {i}")
        self.declare("theta_dot", "output", shape=(2,), unit="rad/s", description="Joint rate {i}")
        self.declare("delta", "output", shape=(2, 4), unit="1", description="Mode {j} of link {i}")
        self.declare("y", "output", shape=(2,), unit="rad", getter=self._y_at,
                     depends_on=("tau",) if self.FEEDTHROUGH else (), description="Output angle {i}")
        self.declare("y_dot", "output", shape=(2,), unit="rad/s", getter=lambda i: self.theta_dot[i],
                     description="Output rate {i}")
        self.declare("y_tip", "output", shape=(2,), unit="rad", getter=lambda i: self.theta[i],
                     description="Tip angle {i}")
        self.declare("deflection_ratio", "output", shape=(2,), unit="1",
                     getter=lambda i: abs(self.theta[i]) / 4.0, description="Stand-in deflection ratio {i}")

    def _y_at(self, index):
        return self.theta[index] + self.FEEDTHROUGH * self.tau[index]

    def advance(self, t, h):
        if t >= self.fail_time:
            self.reject(f"FakeArm: simulated actuator fault in the step from t={t:.6g} s")
        if t >= self.diverge_time:
            self.log(f"FakeArm: state out of range in the step from t={t:.6g} s")
            return False
        if h > self.max_step:
            self.log(f"FakeArm: step {h:.6g} s longer than max_step from t={t:.6g} s")
            return False
        rate = self.damping / self.J            # omega' = tau / J - rate * omega
        decay = math.exp(-rate * h)
        omega_inf = self.tau / self.damping
        omega = self.theta_dot
        self.theta = self.theta + omega_inf * h + (omega - omega_inf) * (1.0 - decay) / rate
        self.theta_dot = omega_inf + (omega - omega_inf) * decay
        return True


class FeedthroughArm(FakeArm):
    description = "FakeArm with direct feedthrough from tau to y (test model)"
    FEEDTHROUGH = 1e-3


class ForceArm(FakeArm):
    description = "FakeArm with its torque input declared in N (test model)"
    TORQUE_UNIT = "N"
