"""The master's cost per communication step against the bare fmpy calls it must make, and against
fmpy's high-level ``setReal`` / ``doStep`` / ``getReal`` loop (`master_overhead`)."""
from __future__ import annotations

import ctypes
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Dict, List, Sequence

from fmpy.fmi2 import fmi2True

from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.fmu3_unit import make_unit
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.scenarios import Scenario
from flexarm.orchestration.studies.bench.implicit import GAUSS_SEIDEL
from flexarm.orchestration.studies.bench.timing import median_of, time_run


def on_instances(scenario: Scenario, fmus, measure: Callable[[List[master.Port]], float]) -> float:
    """Instantiate and initialize the scenario's units as the master does, resolve the start point,
    return measure(ports) (ports in the master's visiting order); the units are freed afterwards."""
    plan = plan_system(scenario.system(fmus))
    units = [make_unit(u.name, u.path, u.description) for u in plan.units]
    try:
        master.set_up(plan, units, scenario.stop_time)
        row = (ctypes.c_double * len(plan.columns))()
        ports = master.make_ports(plan, units, row)
        master.resolve(ports)
        return measure(ports)
    finally:
        for unit in units:
            unit.close()


def bare_fmpy_seconds(ports: Sequence[master.Port], h: float, n_steps: int) -> float:
    """Time of n_steps Gauss-Seidel steps made of the bare fmpy calls alone, values routed."""
    calls = [(p.component, p.row, p.feeds, p.in_buf, p.in_vr, p.n_in, p.set_real if p.n_in else None,
              p.do_step, p.out_vr, p.n_out, p.get_real if p.n_out else None, p.out_view) for p in ports]
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = k * h
        for comp, row, feeds, in_buf, in_vr, n_in, set_real, do_step, out_vr, n_out, get_real, out_view in calls:
            if set_real is not None:
                for i, j in feeds:
                    in_buf[i] = row[j]
                set_real(comp, in_vr, n_in, in_buf)
            do_step(comp, t, h, fmi2True)
            if get_real is not None:
                get_real(comp, out_vr, n_out, out_view)
    return time.perf_counter() - t0


def _instance(port: master.Port) -> Any:
    """The port's fmpy instance (`on_instances` instantiates every unit before measuring)."""
    assert port.unit.fmu is not None, f"{port.unit.name} is not instantiated"
    return port.unit.fmu


def fmpy_api_seconds(ports: Sequence[master.Port], h: float, n_steps: int) -> float:
    """Time of n_steps Gauss-Seidel steps written with fmpy's ``setReal``, ``doStep``, ``getReal``."""
    calls = [(_instance(p), list(p.in_vr), [j for _, j in p.feeds], p.row, list(p.out_vr), p.out_view)
             for p in ports]
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = k * h
        for fmu, in_vr, sources, row, out_vr, out_view in calls:
            if in_vr:
                fmu.setReal(in_vr, [row[j] for j in sources])
            fmu.doStep(t, h)
            if out_vr:
                out_view[:] = fmu.getReal(out_vr)
    return time.perf_counter() - t0


def master_overhead(scenario: Scenario, fmus, n_steps: int, repeats: int, work_dir: Path) -> Dict[str, Any]:
    """Microseconds per communication step: the master (results written as in a run), the bare fmpy
    calls and fmpy's high-level API, on fresh instances each, for the first n_steps of `scenario`."""
    scenario = replace(scenario, stop_time=n_steps * scenario.step)
    h = scenario.step
    if scenario.master != GAUSS_SEIDEL:
        raise ValueError("the bare loops follow the Gauss-Seidel master")
    run = median_of(repeats, lambda: time_run(scenario, fmus, work_dir), "stepping_s")

    def median_us(loop) -> float:
        return statistics.median(on_instances(scenario, fmus, lambda ports: loop(ports, h, n_steps))
                                 for _ in range(repeats)) / n_steps * 1e6

    bare, api = median_us(bare_fmpy_seconds), median_us(fmpy_api_seconds)
    ours = run["us_per_step"]
    return {"steps": n_steps, "status": run["status"], "master_us_per_step": ours, "bare_fmpy_us_per_step": bare,
            "fmpy_api_us_per_step": api, "master_over_bare": ours / bare, "fmpy_api_over_bare": api / bare}
