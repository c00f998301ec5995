"""Runs an FMU stops itself: fmi2Discard with a reason in its log, told apart from failures.

FMI 2.0 lets a co-simulation FMU refuse a step with fmi2Discard; with the reason in its log, that is
the standard's answer of a model whose state left the range where it is valid. The paper's
scenarios do that with the paper's gains (Lewis's weights diverge within a millisecond, the
proposed controller drives |d1| / l1 past 1 after about 40 ms), and the FMUs say so: a faithful
result, not a fault. `discard_stop` reads the status a step returned and the messages logged during
it, and returns where and why the run stopped (`Stop`), or raises `StepFailed` for anything else:
fmi2Error or fmi2Fatal, a discard without a reason in the log.

fmpy 0.3.32's container FMU (`interop.container`) returns a nested fmi2Discard as fmi2Error;
its log then shows the nested FMU's message followed by the container's line for the nested call,
``[plant] fmi2DoStep(currentCommunicationPoint=..., ...) -> fmi2Discard``. Such an fmi2Error, with no
nested call that returned fmi2Error or fmi2Fatal, counts as the nested FMU's discard.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import fmpy

from ..errors import StepFailed

FMI2_STATUS = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
DISCARD, ERROR = 2, 3
#: A nested call as fmpy's container logs it.
NESTED_CALL = re.compile(r"^\[(?P<instance>[^\]]+)\] (?P<function>fmi2\w+)\((?P<arguments>.*)\) -> (?P<status>fmi2\w+)$")
COMMUNICATION_POINT = re.compile(r"currentCommunicationPoint=(?P<time>[^,)]+)")
#: How many of the last messages a failure quotes.
QUOTED_MESSAGES = 3

#: (status, message) of the messages an FMU logged during a call, in order.
Log = Sequence[Tuple[int, str]]



@dataclass(frozen=True)
class Stop:
    """Where and why an FMU stopped a run with fmi2Discard."""

    time: float               # the communication point the run stopped at
    reason: str               # the FMU's message
    instance: str = ""        # the component that discarded its step, in a system or a container
    container: bool = False   # reported by fmpy's container as fmi2Error

    def detail(self) -> str:
        if self.container:
            where = f" of nested FMU {self.instance} (fmpy {fmpy.__version__}'s container returns it as fmi2Error)"
        else:
            where = f" of {self.instance}" if self.instance else ""
        return f"stopped by fmi2Discard{where} at t = {self.time:g} s: {self.reason}"


class StoppedByDiscard(Exception):
    """A run ended by the FMU's `Stop`; a check that meets it passes with its detail."""

    def __init__(self, stop: Stop):
        super().__init__(stop.detail())
        self.stop = stop


def discard_stop(status: int, log: Log, time: float, container: bool = False, instance: str = "") -> Stop:
    """The `Stop` of a step from communication point `time` of `instance` that returned `status`
    with `log` logged during it, `container` if the FMU is fmpy's container (see the module
    docstring); StepFailed unless it is a discard with a reason."""
    if status == DISCARD:
        reasons = [text for level, text in log if level >= DISCARD and not NESTED_CALL.match(text)]
        if reasons:
            return Stop(time, reasons[-1], instance)
        raise StepFailed(f"fmi2DoStep returned fmi2Discard without a reason in the FMU's log{_quoted(log)}")
    if status == ERROR and container:
        stop = _nested_discard(log)
        if stop is not None:
            return stop
    raise StepFailed(f"fmi2DoStep returned {_status_name(status)}{_quoted(log)}")


def _nested_discard(log: Log) -> Optional[Stop]:
    """The Stop of the nested discard in a container's `log`, None if the log shows none or a nested
    call failed; a nested discard without a reason is a failure."""
    texts = [text for _, text in log]
    matches = [(k, NESTED_CALL.match(text)) for k, text in enumerate(texts)]
    calls = [(k, match) for k, match in matches if match]
    if any(match["status"] in ("fmi2Error", "fmi2Fatal") for _, match in calls):
        return None
    discards = [(k, match) for k, match in calls if match["function"] == "fmi2DoStep" and match["status"] == "fmi2Discard"]
    if not discards:
        return None
    k, match = discards[-1]
    previous = max((j for j, _ in calls if j < k), default=-1)
    reasons: List[str] = texts[previous + 1:k]          # what the nested FMU logged during its step
    if not reasons:
        raise StepFailed(f"nested FMU {match['instance']} returned fmi2Discard without a reason in its log")
    point = COMMUNICATION_POINT.search(match["arguments"])
    if point is None:
        raise StepFailed(f"no communication point in the container's log line {texts[k]!r}")
    return Stop(float(point["time"]), reasons[-1], match["instance"], container=True)


def _status_name(status: int) -> str:
    return FMI2_STATUS[status] if 0 <= status < len(FMI2_STATUS) else f"status {status}"


def _quoted(log: Log) -> str:
    messages = [text for level, text in log if level > 0]
    return f"; the FMU logged: {' | '.join(messages[-QUOTED_MESSAGES:])}" if messages else ""
