"""Runs an FMU stops itself: fmi2Discard with a reason in its log, told apart from failures.

FMI 2.0 lets a co-simulation FMU refuse a step with fmi2Discard; with the reason in its log, that is
the standard's answer of a model whose state left the range where it is valid. The paper's
scenarios do that with the paper's gains (Lewis's weights diverge within a millisecond, the
proposed controller drives |d1| / l1 past 1 after about 40 ms), and the FMUs say so: a faithful
result, not a fault. `discard_stop` reads the status a step returned and the messages logged during
it, and returns where and why the run stopped (`Stop`), or raises `StepFailed` for anything else:
fmi2Error or fmi2Fatal, a discard without a reason in the log. The closed-loop FMU
(`interop.container`) discards a step its nested FMUs discard, quoting their reason.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Tuple

from ..errors import StepFailed

FMI2_STATUS = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
DISCARD, ERROR = 2, 3
#: How many of the last messages a failure quotes.
QUOTED_MESSAGES = 3

#: (status, message) of the messages an FMU logged during a call, in order.
Log = Sequence[Tuple[int, str]]



@dataclass(frozen=True)
class Stop:
    """Where and why an FMU stopped a run with fmi2Discard."""

    time: float               # the communication point the run stopped at
    reason: str               # the FMU's message
    instance: str = ""        # the component that discarded its step, in a system
    api: str = "fmi2"         # the FMI version's prefix of the discarding FMU: fmi2 or fmi3

    def detail(self) -> str:
        where = f" of {self.instance}" if self.instance else ""
        return f"stopped by {self.api}Discard{where} at t = {self.time:g} s: {self.reason}"


class StoppedByDiscard(Exception):
    """A run ended by the FMU's `Stop`; a check that meets it passes with its detail."""

    def __init__(self, stop: Stop):
        super().__init__(stop.detail())
        self.stop = stop


def discard_stop(status: int, log: Log, time: float, instance: str = "", api: str = "fmi2") -> Stop:
    """The `Stop` of a step from communication point `time` of `instance` that returned `status`
    with `log` logged during it; StepFailed unless it is a discard with a reason. `api` (``fmi2``,
    ``fmi3``) names the FMI version's functions and statuses (their numbers are the same)."""
    if status == DISCARD:
        reasons = [text for level, text in log if level >= DISCARD]
        if reasons:
            return Stop(time, reasons[-1], instance, api)
        raise StepFailed(f"{api}DoStep returned {api}Discard without a reason in the FMU's log{_quoted(log)}")
    raise StepFailed(f"{api}DoStep returned {_status_name(status, api)}{_quoted(log)}")


def _status_name(status: int, api: str) -> str:
    return FMI2_STATUS[status].replace("fmi2", api) if 0 <= status < len(FMI2_STATUS) else f"status {status}"


def _quoted(log: Log) -> str:
    messages = [text for level, text in log if level > 0]
    return f"; the FMU logged: {' | '.join(messages[-QUOTED_MESSAGES:])}" if messages else ""
