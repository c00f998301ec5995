"""Metrics of a run of the paper's loop, computed from its result rows.

Every engine (co-simulation or monolithic) writes the same CSV columns (see `recorder`) and feeds
the same rows to `LoopMetrics`, so the numbers are comparable across engines; `metrics_from_csv`
recomputes them from a results file. All metrics are taken over the written rows (the output
grid, plus the final row of a run that stopped off the grid), per link i = 1, 2:

* ``rms_output_error``: sqrt(mean(e_i^2)) of the controller's tracking error ``controller.e[i]``
  (the error of the redefined output y_i the controller is fed, paper eq. (5));
* ``rms_tip_error``: sqrt(mean((y_di - y_tip_i)^2)) with the true tip angle ``plant.y_tip[i]``;
* ``tail_max_output_error``, ``tail_max_tip_error``: max of the absolute errors over the last
  quarter of the time reached, t >= t_0 + 0.75 (t_end - t_0) (whether an error settles);
* ``peak_torque``: max |controller.tau[i]|;
* ``peak_mode``: max over j of |plant.delta[i,j]| (largest modal amplitude of link i);
* ``t_invalid``: first time some ``plant.deflection_ratio[i]`` exceeds the plant parameter
  ``deflection_ratio_limit`` (the small-deflection bound of the assumed-modes model), or None.

A metric whose columns are missing is None.
"""
from __future__ import annotations

import math
import re
from collections import deque
from pathlib import Path
from typing import Deque, Dict, List, Optional, Sequence, Tuple

from flexarm.orchestration.cosim.master import Row
from flexarm.orchestration.cosim.recorder import column_name

LIMIT_NAME = "plant.deflection_ratio_limit"
#: The tail is the last quarter of the time reached.
TAIL_FRACTION = 0.75
_INDEXED = re.compile(r"^(?P<base>[^\[]+)\[(?P<i>\d+)(;(?P<j>\d+))?\]$")


def _links(columns: Sequence[str]) -> List[int]:
    links = set()
    for c in columns:
        m = _INDEXED.match(c)
        if m and m["base"] in ("controller.e", "controller.tau", "plant.y_tip", "plant.delta"):
            links.add(int(m["i"]))
    return sorted(links)


class ExactSum:
    """A running sum that is exact until `value` rounds it once (Shewchuk's partials, as math.fsum),
    so a streamed sum equals math.fsum of all the terms."""

    def __init__(self):
        self.partials: List[float] = []
        self.special = 0.0          # sum of the non-finite terms, which partials cannot hold

    def add(self, x: float) -> None:
        if not math.isfinite(x):
            self.special += x
            return
        partials, i = self.partials, 0
        for y in partials:
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo:
                partials[i] = lo
                i += 1
            x = hi
        partials[i:] = [x]

    def value(self) -> float:
        return math.fsum(self.partials) + self.special


class TailMax:
    """The maximum of the values added at times >= a start that only moves forward (a sliding-window
    maximum: a deque of the values not exceeded by any later one, decreasing from the front)."""

    def __init__(self):
        self._candidates: Deque[Tuple[float, float]] = deque()

    def add(self, time: float, value: float, window_start: float) -> None:
        candidates = self._candidates
        while candidates and candidates[-1][1] <= value:
            candidates.pop()
        candidates.append((time, value))
        while candidates[0][0] < window_start:      # the value just added stays: time >= window_start
            candidates.popleft()

    def value(self) -> float:
        return self._candidates[0][1] if self._candidates else 0.0


class LoopMetrics:
    """Streaming accumulator: `add` each row, then `result`. Its memory does not grow with the rows
    (except for the tail maxima's candidates: at most the rows of the last quarter, in practice the
    few peaks of a settling error)."""

    def __init__(self, columns: Sequence[str], constants: Dict[str, float]):
        at = {c: k for k, c in enumerate(columns)}
        self.links = _links(columns)

        def per_link(instance: str, variable: str) -> Optional[List[int]]:
            found = [at.get(column_name(instance, f"{variable}[{i}]")) for i in self.links]
            positions = [k for k in found if k is not None]
            return positions if positions and len(positions) == len(found) else None

        self._e = per_link("controller", "e")
        self._yd = per_link("trajectory", "y_d")
        self._ytip = per_link("plant", "y_tip")
        self._tau = per_link("controller", "tau")
        self._ratio = per_link("plant", "deflection_ratio")
        delta = [[k for c, k in at.items() if c.startswith(f"plant.delta[{i};")] for i in self.links]
        self._delta: Optional[List[List[int]]] = delta if all(delta) else None
        self._tip: Optional[List[Tuple[int, int]]] = \
            list(zip(self._yd, self._ytip)) if self._yd and self._ytip else None
        self.limit = constants.get(LIMIT_NAME)
        n = len(self.links)
        self.rows = 0
        self.t_first = self.t_last = 0.0
        self._squares_e = [ExactSum() for _ in range(n)]
        self._squares_tip = [ExactSum() for _ in range(n)]
        self._tail_e = [TailMax() for _ in range(n)]
        self._tail_tip = [TailMax() for _ in range(n)]
        self._peak_tau = [0.0] * n
        self._peak_mode = [0.0] * n
        self.t_invalid: Optional[float] = None

    def _tail_start(self) -> float:
        return self.t_first + TAIL_FRACTION * (self.t_last - self.t_first)

    def add(self, time: float, values: Row) -> None:
        if not self.rows:
            self.t_first = time
        self.rows += 1
        self.t_last = time
        tail_start = self._tail_start()
        for n in range(len(self.links)):
            if self._e:
                error = abs(values[self._e[n]])
                self._squares_e[n].add(error * error)
                self._tail_e[n].add(time, error, tail_start)
            if self._tip:
                yd, ytip = self._tip[n]
                error = abs(values[yd] - values[ytip])
                self._squares_tip[n].add(error * error)
                self._tail_tip[n].add(time, error, tail_start)
            if self._tau:
                self._peak_tau[n] = max(self._peak_tau[n], abs(values[self._tau[n]]))
            if self._delta:
                self._peak_mode[n] = max(self._peak_mode[n], *(abs(values[k]) for k in self._delta[n]))
        if (self._ratio and self.limit is not None and self.t_invalid is None
                and any(values[k] > self.limit for k in self._ratio)):
            self.t_invalid = time

    def result(self) -> Dict[str, object]:
        rows = self.rows

        def rms(sums: List[ExactSum]) -> Optional[List[float]]:
            return [math.sqrt(s.value() / rows) for s in sums] if rows else None

        def tail_max(tails: List[TailMax]) -> Optional[List[float]]:
            return [t.value() for t in tails] if rows else None

        return {
            "t_invalid": self.t_invalid,
            "rms_output_error": rms(self._squares_e) if self._e else None,
            "rms_tip_error": rms(self._squares_tip) if self._tip else None,
            "tail_max_output_error": tail_max(self._tail_e) if self._e else None,
            "tail_max_tip_error": tail_max(self._tail_tip) if self._tip else None,
            "peak_torque": list(self._peak_tau) if self._tau and rows else None,
            "peak_mode": list(self._peak_mode) if self._delta and rows else None,
        }


def metrics_from_csv(path: Path, constants: Dict[str, float]) -> Dict[str, object]:
    """Recompute the metrics of a results file written by `recorder.CsvRecorder`."""
    with open(path) as f:
        header = [c.strip('"') for c in f.readline().rstrip("\n").split(",")]
        metrics = LoopMetrics(header[1:], constants)
        for line in f:
            values = [float(v) for v in line.split(",")]
            metrics.add(values[0], values[1:])
    return metrics.result()
