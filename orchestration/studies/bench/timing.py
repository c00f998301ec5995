"""How the bench times things: one engine run with its set-up and stepping apart (`time_run`), the
median of repeats (`median_of`), the time per call of a fast function (`per_call_us`), and the
machine the numbers come from (`machine`)."""
from __future__ import annotations

import math
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Dict

import fmpy
import numpy as np
import pythonfmu

from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.engines.runner import ENGINES, ResultSink
from flexarm.orchestration.engines.scenarios import Scenario


class TimedSink:
    """A `master.RowSink` that passes rows on and notes when the first and the last row came, in wall
    time and in the CPU time of the thread that runs the loop. The CPU clock is read inside the wall
    clock's interval (after it at the start, before it at the end): reading the thread's CPU time can
    take tens of microseconds, which would otherwise count to the CPU time only."""

    def __init__(self, inner):
        self.inner = inner
        self.began = self.last = None
        self.cpu_began = self.cpu_last = 0.0
        self.rows = 0

    def begin(self, columns, constants):
        self.inner.begin(columns, constants)
        self.began, self.cpu_began = time.perf_counter(), time.thread_time()

    def row(self, t, values):
        self.inner.row(t, values)
        self.cpu_last = time.thread_time()
        self.last = time.perf_counter()
        self.rows += 1


def median_of(repeats: int, measure: Callable[[], Dict[str, Any]], key: str) -> Dict[str, Any]:
    """Run `measure` `repeats` times; the run with the median `key`, with every repeat's value."""
    runs = sorted((measure() for _ in range(repeats)), key=lambda r: r[key])
    chosen = dict(runs[(len(runs) - 1) // 2])
    chosen[f"{key}_repeats"] = [r[key] for r in runs]
    return chosen


def per_call_us(function: Callable[[], object], seconds: float, repeats: int) -> float:
    """Median over `repeats` of the time per call, each repeat calling for at least `seconds`."""
    function()
    number, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds / 10:
        function()
        number += 1
    number = max(1, number * 10)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            function()
        samples.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(samples)


def machine() -> Dict[str, Any]:
    return {"cpu_count": os.cpu_count(), "machine": platform.machine(),
            "processor": platform.processor() or None, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "fmpy": fmpy.__version__,
            "pythonfmu": pythonfmu.__version__}


def time_run(scenario: Scenario, fmus: Dict[str, Path], work_dir: Path) -> Dict[str, Any]:
    """One run of `scenario` writing its CSV like `runner.run_scenario`; its times and how it ended."""
    out_dir = Path(tempfile.mkdtemp(prefix="run_", dir=work_dir))
    sink = TimedSink(ResultSink(out_dir))
    t0 = time.perf_counter()
    try:
        outcome = ENGINES[scenario.engine](scenario, fmus, sink, NoProgress(), master.StopRequest())
    finally:
        sink.inner.close()
    total = time.perf_counter() - t0
    simulated = outcome.t_end   # every run starts at t = 0
    stepping = (sink.last - sink.began) if sink.rows else math.nan
    cpu = (sink.cpu_last - sink.cpu_began) if sink.rows else math.nan
    return {"scenario": scenario.name, "engine": scenario.engine, "master": scenario.master,
            "stop_time": scenario.stop_time,
            "step": scenario.step, "status": outcome.status, "t_end": outcome.t_end,
            "macro_steps": outcome.macro_steps, "iteration": outcome.iteration,
            "setup_s": sink.began - t0 if sink.began else math.nan,
            "stepping_s": stepping, "wall_s": total,
            "s_per_sim_s": stepping / simulated if simulated > 0 else math.nan,
            "cpu_s_per_sim_s": cpu / simulated if simulated > 0 else math.nan,
            "us_per_step": stepping / outcome.macro_steps * 1e6 if outcome.macro_steps else math.nan}
