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
from array import array
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .recorder import column_name

LIMIT_NAME = "plant.deflection_ratio_limit"
_INDEXED = re.compile(r"^(?P<base>[^\[]+)\[(?P<i>\d+)(;(?P<j>\d+))?\]$")


def _links(columns: Sequence[str]) -> List[int]:
    links = set()
    for c in columns:
        m = _INDEXED.match(c)
        if m and m["base"] in ("controller.e", "controller.tau", "plant.y_tip", "plant.delta"):
            links.add(int(m["i"]))
    return sorted(links)


class LoopMetrics:
    """Streaming accumulator: `add` each row, then `result`."""

    def __init__(self, columns: Sequence[str], constants: Dict[str, float]):
        at = {c: k for k, c in enumerate(columns)}
        self.links = _links(columns)

        def per_link(instance: str, variable: str) -> Optional[List[int]]:
            found = [at.get(column_name(instance, f"{variable}[{i}]")) for i in self.links]
            return None if not found or None in found else found

        self._e = per_link("controller", "e")
        self._yd = per_link("trajectory", "y_d")
        self._ytip = per_link("plant", "y_tip")
        self._tau = per_link("controller", "tau")
        self._ratio = per_link("plant", "deflection_ratio")
        self._delta = [[k for c, k in at.items() if c.startswith(f"plant.delta[{i};")] for i in self.links]
        if not all(self._delta):
            self._delta = None
        self._tip = self._yd and self._ytip and list(zip(self._yd, self._ytip))
        self.limit = constants.get(LIMIT_NAME)
        n = len(self.links)
        self._time = array("d")
        self._abs_e = [array("d") for _ in range(n)]
        self._abs_tip = [array("d") for _ in range(n)]
        self._peak_tau = [0.0] * n
        self._peak_mode = [0.0] * n
        self.t_invalid: Optional[float] = None

    def add(self, time: float, values: Sequence[float]) -> None:
        self._time.append(time)
        for n in range(len(self.links)):
            if self._e:
                self._abs_e[n].append(abs(values[self._e[n]]))
            if self._tip:
                yd, ytip = self._tip[n]
                self._abs_tip[n].append(abs(values[yd] - values[ytip]))
            if self._tau:
                self._peak_tau[n] = max(self._peak_tau[n], abs(values[self._tau[n]]))
            if self._delta:
                self._peak_mode[n] = max(self._peak_mode[n], *(abs(values[k]) for k in self._delta[n]))
        if (self._ratio and self.limit is not None and self.t_invalid is None
                and any(values[k] > self.limit for k in self._ratio)):
            self.t_invalid = time

    def result(self) -> Dict[str, object]:
        t = self._time
        tail_from = t[0] + 0.75 * (t[-1] - t[0]) if t else 0.0
        first_tail = next((k for k, tk in enumerate(t) if tk >= tail_from), len(t))

        def rms(series: List[array]) -> Optional[List[float]]:
            return [math.sqrt(math.fsum(v * v for v in s) / len(s)) for s in series] if t else None

        def tail_max(series: List[array]) -> Optional[List[float]]:
            return [max(s[first_tail:], default=0.0) for s in series] if t else None

        return {
            "t_invalid": self.t_invalid,
            "rms_output_error": rms(self._abs_e) if self._e else None,
            "rms_tip_error": rms(self._abs_tip) if self._tip else None,
            "tail_max_output_error": tail_max(self._abs_e) if self._e else None,
            "tail_max_tip_error": tail_max(self._abs_tip) if self._tip else None,
            "peak_torque": list(self._peak_tau) if self._tau and t else None,
            "peak_mode": list(self._peak_mode) if self._delta and t else None,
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
