"""A small slave exercising every feature of FlexarmSlave, built into an FMU by the tests.

It is copied into the FMU's package copy next to its ``base`` package, hence the relative import.
Model: a first-order lag per channel, x' = (gain * u - x) / tau, integrated exactly over each step,
with a direct-feedthrough output y_ff = x + d * u.
"""
import math

import numpy as np

from .base import FlexarmSlave


class DemoSlave(FlexarmSlave):
    description = "Two first-order lags with a direct feedthrough output (test model)"
    default_experiment = dict(start_time=0.0, stop_time=1.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("u", "input", shape=(2,), unit="N.m", start=0.0, min=-100.0, max=100.0,
                     description="Input torque of channel {i}")
        self.declare("tau", "parameter", unit="s", start=0.5, min=1e-3, max=10.0,
                     description="Time constant of both lags")
        self.declare("gain", "parameter", unit="1", start=1.0, min=0.0, max=10.0, variability="tunable",
                     description="Static gain of both lags")
        self.declare("d", "parameter", unit="1", start=0.1, min=0.0, max=1.0,
                     description="Direct feedthrough factor")
        self.declare("n_sub", "parameter", kind=int, start=2, min=1, max=4,
                     description="Number of sub-steps per communication step")
        self.declare("hold", "input", kind=bool, start=False,
                     description="Freeze the lag states when true")
        self.declare("corner", "calculatedParameter", unit="Hz",
                     description="Corner frequency 1/(2 pi tau)")
        self.declare("x", "output", shape=(2,), unit="N.m", description="Lag state of channel {i}")
        self.declare("y_ff", "output", shape=(2,), unit="N.m", depends_on=("u",), getter=self._y_ff,
                     description="Lag state plus feedthrough of channel {i}")
        self.declare("steps", "output", kind=int, description="Number of completed steps")
        self.declare("m", "local", shape=(2, 2), unit="kg.m2", description="Demo matrix entry ({i},{j})")

    def _y_ff(self, index):
        return self.x[index] + self.d * self.u[index]

    def on_initialize(self):
        if self.tau * self.n_sub > 20.0:
            self.reject(f"tau * n_sub = {self.tau * self.n_sub} is too large")
        self.corner = 1.0 / (2.0 * math.pi * self.tau)
        self.m = np.eye(2) * self.tau
        self.log(f"initialized: corner frequency {self.corner:.3f} Hz (100 % of tau used)")

    def advance(self, t, h):
        if self.hold:
            self.warn_once("hold", "states held constant while hold is true")
        else:
            decay = math.exp(-h / self.tau)
            self.x = self.gain * self.u + (self.x - self.gain * self.u) * decay
        self.steps += 1
        return bool(np.all(np.abs(self.x) < 50.0))
