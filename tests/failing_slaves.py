"""Test models whose steps from t = REFUSED_FROM on are refused, each in its own way, built into FMUs
by the tests: a model that stops with fmi2Discard and says why (as the project's FMUs do when the
paper's scenarios diverge), one that discards without a word, one that reports fmi2Error.

Copied into the FMU's package copy next to ``demo_slave.py``, hence the relative import.
"""
from pythonfmu.enums import Fmi2Status

from .demo_slave import DemoSlave

#: The first communication point whose step is refused, s (the demo model steps 0.01 s).
REFUSED_FROM = 0.02


class _RefusesLateSteps(DemoSlave):
    def advance(self, t, h):
        if t >= REFUSED_FROM - 1e-9:
            return self.refuse(t)
        return super().advance(t, h)

    def refuse(self, t: float) -> bool:
        raise NotImplementedError


class LoggedDiscard(_RefusesLateSteps):
    description = "The demo model, discarding its steps from t = 0.02 s with the reason in its log (test model)"

    def refuse(self, t):
        self.log(f"LoggedDiscard: the state left its range in the step from t = {t:g} s", Fmi2Status.discard)
        return False


class SilentDiscard(_RefusesLateSteps):
    description = "The demo model, discarding its steps from t = 0.02 s without a message (test model)"

    def refuse(self, t):
        return False


class ErrorInStep(_RefusesLateSteps):
    description = "The demo model, whose steps from t = 0.02 s fail with fmi2Error (test model)"

    def refuse(self, t):
        self.reject(f"ErrorInStep: the step from t = {t:g} s fails")
