"""``flexarm bench --long``: long closed-loop runs, and the energy of the free, undamped arm.

Closed loop. Each of the paper's scenarios (`scenarios.paper_scenarios`) runs to LONG_STOP_TIME
(1000 s), its results streamed to a CSV every LONG_OUTPUT_INTERVAL. A run that ends before
SCREEN_TIME (20 s) did not stay bounded over 20 s and is reported as such. For every run:

* weights: the running maximum of the controller's weight norms (W_norm, V_norm) at checkpoints
  (CHECKPOINT_FRACTIONS of the stop time) and its growth over the second half of the run reached,
  max over [0, T] / max over [0, T/2] - 1; the norms count as bounded when that growth is at most
  WEIGHT_GROWTH_SLACK;
* memory: the process's resident set size at the checkpoints; flat when it grew by at most
  MEMORY_SLACK_MB after the first checkpoint (results are streamed, the loop metrics stream too);
* the run's metrics (`metrics`).

Energy. The arm with structural damping 0, no joint friction and no torque, started with both
joints turning and the first mode of each link deflected, keeps its kinetic plus elastic energy.
The relative drift max |E(t) - E(0)| / E(0) up to ENERGY_TIME (1000 s) is measured for the plain
model (`ArmModel` with its integrator) and for the FMU (output ``energy``, communication step
ENERGY_STEP), at the checkpoints, with two sets of integrator tolerances (ENERGY_TOLERANCES):

* the plant's defaults (rtol 1e-4, atol 1e-7): the drift is a property of that default, the
  L-stable ROS34PW2 damping what it does not resolve; the loss grows faster than linearly after
  the first hundred seconds and reaches several percent over 1000 s;
* tight ones (rtol 1e-8, atol 1e-11): the drift is smaller by about the ratio of the tolerances
  and grows linearly in time, so the model itself conserves the energy and the loss at the
  defaults is the integrator's.
"""
from __future__ import annotations

import math
import os
import resource
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, TypedDict, cast

import numpy as np
from fmpy import read_model_description

from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.fmu_unit import FmuUnit
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.cosim.recorder import column_name
from flexarm.orchestration.engines.runner import ENGINES, ResultSink
from flexarm.orchestration.engines.scenarios import CONTROLLER, PLANT_MODEL, Scenario, paper_scenarios

LONG_STOP_TIME = 1000.0
SCREEN_TIME = 20.0
LONG_OUTPUT_INTERVAL = 0.1
CHECKPOINT_FRACTIONS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
WEIGHT_GROWTH_SLACK = 0.01
MEMORY_SLACK_MB = 5.0
WEIGHT_NORMS = ("W_norm", "V_norm")

ENERGY_TIME = 1000.0
ENERGY_STEP = 0.01
#: Integrator tolerances of the energy check by name; None: the plant's defaults.
ENERGY_TOLERANCES: Dict[str, Optional[Dict[str, float]]] = {"default": None,
                                                              "tight": {"rtol": 1e-8, "atol": 1e-11}}
#: The free arm's start: joint rates (rad/s) and the first modal coordinate of each link (m).
FREE_THETA_DOT = (0.5, -0.3)
FREE_DELTA_1 = (0.01, -0.01)


def resident_mb() -> float:
    """Resident set size of this process, MB (the peak where the current one cannot be read)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except OSError:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / 2 ** 20 if sys.platform == "darwin" else peak / 2 ** 10


class WatchingSink:
    """Passes rows on to a `ResultSink` and notes, at each checkpoint time, the running maximum of the
    weight norms and the resident memory."""

    def __init__(self, inner: ResultSink, checkpoints: Sequence[float]):
        self.inner = inner
        self.checkpoints = list(checkpoints)
        self.samples: List[Dict[str, float]] = []
        self._norms: List[int] = []
        self._peaks: List[float] = []
        self._next = 0

    def begin(self, columns, constants):
        self.inner.begin(columns, constants)
        self._norms = [columns.index(column_name(CONTROLLER, n)) for n in WEIGHT_NORMS
                       if column_name(CONTROLLER, n) in columns]
        self._peaks = [0.0] * len(self._norms)

    def row(self, time, values):
        self.inner.row(time, values)
        for n, k in enumerate(self._norms):
            self._peaks[n] = max(self._peaks[n], abs(values[k]))
        while self._next < len(self.checkpoints) and time >= self.checkpoints[self._next] - 1e-9:
            self.samples.append(self._sample(time))
            self._next += 1

    def _sample(self, time: float) -> Dict[str, float]:
        return {"t": time, "rss_mb": resident_mb(), **dict(zip(WEIGHT_NORMS, self._peaks))}

    def final(self, time: float) -> List[Dict[str, float]]:
        """The samples, with one at `time` (the end of the run) if the last checkpoint was not reached."""
        if not self.samples or self.samples[-1]["t"] < time:
            self.samples.append(self._sample(time))
        return self.samples


def _growth(samples: List[Dict[str, float]], name: str) -> Optional[float]:
    """max over [0, T] / max over [0, T/2] - 1 of the running maxima sampled, T the last sample's time."""
    if name not in samples[-1]:
        return None
    end = samples[-1]
    half = [s for s in samples if s["t"] <= end["t"] / 2]
    if not half:
        return None
    if half[-1][name] == 0.0:
        return 0.0 if end[name] == 0.0 else math.inf
    return end[name] / half[-1][name] - 1.0


def closed_loop_check(scenario: Scenario, fmus: Mapping[str, Path], work_dir: Path,
                      stop_time: float = LONG_STOP_TIME) -> Dict[str, object]:
    """Run `scenario` to `stop_time` (a screen time and checkpoints scaled with it) and check it."""
    scenario = replace(scenario, stop_time=stop_time, output_interval=LONG_OUTPUT_INTERVAL
                       if LONG_OUTPUT_INTERVAL <= stop_time else None)
    screen = SCREEN_TIME * stop_time / LONG_STOP_TIME
    out_dir = Path(tempfile.mkdtemp(prefix=f"{scenario.name}_", dir=work_dir))
    sink = WatchingSink(ResultSink(out_dir), [f * stop_time for f in CHECKPOINT_FRACTIONS])
    try:
        outcome = ENGINES[scenario.engine](scenario, fmus, sink, NoProgress(), master.StopRequest())
    finally:
        sink.inner.close()
    samples = sink.final(outcome.t_end)
    growth = {name: _growth(samples, name) for name in WEIGHT_NORMS}
    memory = [s["rss_mb"] for s in samples]
    return {
        "scenario": scenario.name, "stop_time": stop_time, "status": outcome.status, "t_end": outcome.t_end,
        "message": outcome.message, "screen_time": screen, "bounded_over_screen_time": outcome.t_end >= screen,
        "weight_growth": growth,
        "weights_bounded": all(g is not None and g <= WEIGHT_GROWTH_SLACK for g in growth.values()),
        "rss_growth_mb": memory[-1] - memory[0], "memory_flat": memory[-1] - memory[0] <= MEMORY_SLACK_MB,
        "rows": sink.inner.recorder.rows if sink.inner.recorder else 0,
        "samples": samples, "metrics": sink.inner.metrics.result() if sink.inner.metrics else None,
    }


# -- the free, undamped arm --------------------------------------------------------------------------

def _drift(energies: Sequence[float]) -> float:
    e0 = energies[0]
    return max(abs(e - e0) for e in energies) / e0


def model_energy_drift(duration: float = ENERGY_TIME,
                       tolerances: Optional[Dict[str, float]] = None) -> Dict[str, object]:
    """Relative energy drift of the plain model (`ArmModel` and its integrator, with `tolerances`
    ``{"rtol": .., "atol": ..}`` or the integrator's defaults)."""
    from flexarm.fmus.plant.arm_model import MAX_MODES, ArmModel, ArmParameters
    from flexarm.fmus.plant.integrator import Ros34pw2Integrator

    model = ArmModel(ArmParameters(damping=0.0))
    delta = np.zeros((2, MAX_MODES))
    delta[:, 0] = FREE_DELTA_1
    x = model.initial_state(theta_dot=FREE_THETA_DOT, delta=delta)
    integrator = Ros34pw2Integrator(model, **cast(Dict[str, Any], tolerances or {}))   # rtol, atol
    t, energies, samples = 0.0, [model.energy(x)], []
    for end in (f * duration for f in CHECKPOINT_FRACTIONS):
        x = integrator.advance(x, np.zeros(2), end - t)
        t = end
        energies.append(model.energy(x))
        samples.append({"t": t, "relative_drift": _drift(energies)})
    return {"duration": duration, "rtol": integrator.rtol, "atol": integrator.atol,
            "relative_drift": _drift(energies), "samples": samples}


def fmu_energy_drift(fmu: Path, duration: float = ENERGY_TIME, step: float = ENERGY_STEP,
                     tolerances: Optional[Dict[str, float]] = None) -> Dict[str, object]:
    """Relative drift of the FMU's ``energy`` output, read after every step; `tolerances` sets the
    FMU's parameters ``rtol`` and ``atol`` (None: their start values)."""
    description = read_model_description(str(fmu))
    variables = {v.name: v for v in description.modelVariables}
    values = {"damping": 0.0, "tau[1]": 0.0, "tau[2]": 0.0, "theta_dot0[1]": FREE_THETA_DOT[0],
              "theta_dot0[2]": FREE_THETA_DOT[1], "delta0[1,1]": FREE_DELTA_1[0], "delta0[2,1]": FREE_DELTA_1[1],
              **(tolerances or {})}
    unit = FmuUnit(PLANT_MODEL, fmu, description)
    n_steps = round(duration / step)
    checkpoints = [max(1, round(f * n_steps)) for f in CHECKPOINT_FRACTIONS]   # in steps
    try:
        unit.instantiate()
        unit.set_values([(variables[name], value) for name, value in values.items()])
        unit.initialize(0.0, duration)
        used = {name: unit.read_real(variables[name]) for name in ("rtol", "atol")}
        energy = variables["energy"]
        e0 = unit.read_real(energy)
        worst = 0.0
        samples: List[Dict[str, float]] = []
        for k in range(n_steps):
            unit.call("fmi2DoStep", unit.slave.doStep, k * step, step, time=k * step)
            worst = max(worst, abs(unit.read_real(energy) - e0) / e0)
            while len(samples) < len(checkpoints) and checkpoints[len(samples)] <= k + 1:
                samples.append({"t": (k + 1) * step, "relative_drift": worst})
    finally:
        unit.close()
    return {"duration": duration, "step": step, **used, "relative_drift": worst, "samples": samples}


class EnergyCheck(TypedDict):
    """One set of ENERGY_TOLERANCES (by name) and the model's and the FMU's energy drift with it."""
    tolerances: str
    model: Dict[str, Any]
    fmu: Dict[str, Any]


class LongRuns(TypedDict):
    """The report of `long_runs`: the `closed_loop_check` of each paper scenario, the energy checks."""
    closed_loop: List[Dict[str, Any]]
    energy: List[EnergyCheck]


def energy_drifts(plant_fmu: Path, duration: float = ENERGY_TIME, say=lambda line: None) -> List[EnergyCheck]:
    """The energy check of the module docstring: the model's and the FMU's drift with each set of
    ENERGY_TOLERANCES."""
    results: List[EnergyCheck] = []
    for name, tolerances in ENERGY_TOLERANCES.items():
        say(f"energy of the free arm, {name} tolerances")
        results.append({"tolerances": name, "model": model_energy_drift(duration, tolerances),
                        "fmu": fmu_energy_drift(plant_fmu, duration, tolerances=tolerances)})
    return results


def long_runs(fmus: Mapping[str, Path], say=lambda line: None) -> LongRuns:
    """Every check of the module docstring at full length (minutes)."""
    with tempfile.TemporaryDirectory(prefix="flexarm_long_") as work:
        runs = []
        for scenario in paper_scenarios():
            say(f"long run {scenario.name}")
            runs.append(closed_loop_check(scenario, fmus, Path(work)))
    return {"closed_loop": runs, "energy": energy_drifts(Path(fmus[PLANT_MODEL]), say=say)}


def format_long_runs(report: LongRuns) -> str:
    lines = [f"{'long run':<26} {'status':<10} {'t_end s':>8} {'W growth':>9} {'V growth':>9} "
             f"{'bounded':>8} {'RSS +MB':>8} {'rows':>7}"]
    for r in report["closed_loop"]:
        growth = r["weight_growth"]
        g = ["-" if growth[n] is None else f"{growth[n]:.3g}" for n in WEIGHT_NORMS]
        lines.append(f"{r['scenario']:<26} {r['status']:<10} {r['t_end']:>8g} {g[0]:>9} {g[1]:>9} "
                     f"{str(r['weights_bounded']):>8} {r['rss_growth_mb']:>8.2f} {r['rows']:>7}")
    for check in report["energy"]:
        for engine in ("model", "fmu"):
            e = check[engine]
            lines.append(f"energy drift of the free undamped arm ({engine}, {check['tolerances']} tolerances rtol "
                         f"{e['rtol']:.0e} atol {e['atol']:.0e}) over {e['duration']:g} s: {e['relative_drift']:.3g}")
    return "\n".join(lines)
