"""``flexarm bench``: how fast the engines run the paper's loop, and where the time goes.

One run measures, each timing the median of `Settings.repeats` repeats (fresh FMU instances):

* runs: wall time per simulated second of the co-simulation and monolithic engines on a fixed set
  of scenarios (`SCENARIOS`: one that runs its whole stop time, the reference, and one that
  diverges early), at the project's default communication step. The set-up (loading and
  initializing the FMUs or models) is timed apart; ``s_per_sim_s`` is the stepping time, from the
  first result row to the last, divided by the simulated time reached;
* the monolithic engine over the start of the reference run (`Settings.mono_start_time`, 2 s:
  the chattering of the switching term and the start of its sliding, the costliest part of a
  run), ``mono_start_s_per_sim_s``, with a cProfile split of that run (the compiled integration,
  the decisions at events, the rows, the rest);
* scaling: the reference scenario at 1x, 2x and 4x its stop time, and at 2x, 1x and 0.5x its step;
* overhead: the master's cost per communication step against the bare fmpy calls it must make
  (per instance: fmi2SetReal of the connected inputs, fmi2DoStep, fmi2GetReal of the outputs,
  through fmpy's bound functions on preallocated buffers, with the values routed), on the
  stand-in FMUs (`packaging.stand_ins`, almost free to step, so the master's own cost shows)
  and on the project's; also fmpy's high-level ``setReal`` / ``doStep`` / ``getReal`` loop;
* right-hand sides, in microseconds per call: ``ArmModel.derivative``, ``ArmModel.mass_and_bias``
  (the generated closed-form M(q) and C(q, qdot) qdot), each controller law's torque and weight
  derivative (``torque_and_derivative``);
* profile: cProfile of a short co-simulation of the reference scenario, split into the plant's,
  the controller's and the trajectory's doStep, the fmpy/binary layer around them, get/set,
  writing results, the loop itself and the set-up;
* FMU state: microseconds of an fmi2GetFMUstate + fmi2SetFMUstate round trip (and the
  fmi2FreeFMUstate of the copy) of the plant FMU, ``state_roundtrip_us``;
* ``--reproduce``: wall time of ``flexarm reproduce`` in a fresh process;
* ``--long``: the long runs of `long_runs` (minutes).

A figure that cannot be measured in this installation (no monolithic engine, no ``reproduce``
command) is null in the JSON and named under ``missing``. Nothing is asserted: the numbers are
for comparing machines and versions.
"""
from __future__ import annotations

import cProfile
import ctypes
import math
import os
import platform
import pstats
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import fmpy
import numpy as np
import pythonfmu
from fmpy.fmi2 import fmi2True

from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.fmu_unit import FmuUnit
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.runner import ENGINES, ResultSink, find_fmus
from flexarm.orchestration.engines.scenarios import PLANT, Scenario, make_scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.stand_ins import build_stand_ins, stand_in_dir
from flexarm.orchestration.studies.long_runs import format_long_runs, long_runs


@dataclass(frozen=True)
class Settings:
    stop_time: float            # s, reference scenario (the scaling runs go to 4x)
    diverging_stop_time: float  # s, stop time of the diverging scenario, if it does not diverge
    overhead_steps: int         # communication steps of the stand-in overhead runs
    overhead_time: float        # s, simulated time of the project-FMU overhead runs
    profile_time: float         # s, simulated time of the profiled run
    rhs_seconds: float          # s, least time per repeat of a right-hand-side timing
    repeats: int
    mono_start_time: float      # s, simulated time of the monolithic run over the start


FULL = Settings(stop_time=0.1, diverging_stop_time=1.0, overhead_steps=2000, overhead_time=0.02,
                profile_time=0.05, rhs_seconds=0.2, repeats=3, mono_start_time=2.0)
QUICK = Settings(stop_time=0.004, diverging_stop_time=0.1, overhead_steps=200, overhead_time=0.002,
                 profile_time=0.004, rhs_seconds=0.02, repeats=1, mono_start_time=0.2)

#: The reference scenario runs its whole stop time; the other diverges early (case 1 with the tip output).
REFERENCE = make_scenario(1, "proposed", 0.0)
DIVERGING = make_scenario(1, "proposed", 1.0)
SCENARIOS = (REFERENCE, DIVERGING)
STOP_TIME_FACTORS = (1, 2, 4)
STEP_FACTORS = (2.0, 1.0, 0.5)


# -- timing helpers -------------------------------------------------------------------------------

class TimedSink:
    """A `master.RowSink` that passes rows on and notes when the first and the last row came."""

    def __init__(self, inner):
        self.inner = inner
        self.began = self.last = None
        self.rows = 0

    def begin(self, columns, constants):
        self.inner.begin(columns, constants)
        self.began = time.perf_counter()

    def row(self, t, values):
        self.inner.row(t, values)
        self.last = time.perf_counter()
        self.rows += 1


def median_of(repeats: int, measure: Callable[[], Dict[str, object]], key: str) -> Dict[str, object]:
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


def machine() -> Dict[str, object]:
    return {"cpu_count": os.cpu_count(), "machine": platform.machine(),
            "processor": platform.processor() or None, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "fmpy": fmpy.__version__,
            "pythonfmu": pythonfmu.__version__}


# -- engine runs ------------------------------------------------------------------------------------

def time_run(scenario: Scenario, fmus: Dict[str, Path], work_dir: Path) -> Dict[str, object]:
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
    return {"scenario": scenario.name, "engine": scenario.engine, "stop_time": scenario.stop_time,
            "step": scenario.step, "status": outcome.status, "t_end": outcome.t_end,
            "macro_steps": outcome.macro_steps, "setup_s": sink.began - t0 if sink.began else math.nan,
            "stepping_s": stepping, "wall_s": total,
            "s_per_sim_s": stepping / simulated if simulated > 0 else math.nan,
            "us_per_step": stepping / outcome.macro_steps * 1e6 if outcome.macro_steps else math.nan}


def engine_runs(engine: str, settings: Settings, fmus, work_dir: Path, missing: List[str]) -> List[Dict[str, object]]:
    """The scenario runs and the scaling runs of one engine; [] (and a note in `missing`) if it is absent."""
    stop = {REFERENCE.name: settings.stop_time, DIVERGING.name: settings.diverging_stop_time}
    plan = [(replace(s, engine=engine, stop_time=stop[s.name]), "scenario") for s in SCENARIOS]
    base = replace(REFERENCE, engine=engine, stop_time=settings.stop_time)
    plan += [(replace(base, stop_time=settings.stop_time * f), f"stop time x{f}") for f in STOP_TIME_FACTORS[1:]]
    plan += [(replace(base, step=base.step * f), f"step x{f:g}") for f in STEP_FACTORS if f != 1.0]
    results = []
    for scenario, role in plan:
        try:
            result = median_of(settings.repeats, lambda: time_run(scenario, fmus, work_dir), "stepping_s")
        except ConfigurationError as error:
            missing.append(f"{engine}: {error}")
            return []
        results.append({"role": role, **result})
    return results


# -- master overhead -------------------------------------------------------------------------------

def _on_instances(scenario: Scenario, fmus, measure: Callable[[List[master.Port]], float]) -> float:
    """Instantiate and initialize the scenario's units as the master does, resolve the start point,
    return measure(ports) (ports in the master's visiting order); the units are freed afterwards."""
    plan = plan_system(scenario.system(fmus))
    units = [FmuUnit(u.name, u.path, u.description) for u in plan.units]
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


def fmpy_api_seconds(ports: Sequence[master.Port], h: float, n_steps: int) -> float:
    """Time of n_steps Gauss-Seidel steps written with fmpy's ``setReal``, ``doStep``, ``getReal``."""
    calls = [(p.unit.fmu, list(p.in_vr), [j for _, j in p.feeds], p.row, list(p.out_vr), p.out_view)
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


def master_overhead(scenario: Scenario, fmus, n_steps: int, repeats: int, work_dir: Path) -> Dict[str, object]:
    """Microseconds per communication step: the master (results written as in a run), the bare fmpy
    calls and fmpy's high-level API, on fresh instances each, for the first n_steps of `scenario`."""
    scenario = replace(scenario, stop_time=n_steps * scenario.step)
    h = scenario.step
    if scenario.master != "gauss-seidel":
        raise ValueError("the bare loops follow the Gauss-Seidel master")
    run = median_of(repeats, lambda: time_run(scenario, fmus, work_dir), "stepping_s")

    def median_us(loop) -> float:
        return statistics.median(_on_instances(scenario, fmus, lambda ports: loop(ports, h, n_steps))
                                 for _ in range(repeats)) / n_steps * 1e6

    bare, api = median_us(bare_fmpy_seconds), median_us(fmpy_api_seconds)
    ours = run["us_per_step"]
    return {"steps": n_steps, "status": run["status"], "master_us_per_step": ours, "bare_fmpy_us_per_step": bare,
            "fmpy_api_us_per_step": api, "master_over_bare": ours / bare, "fmpy_api_over_bare": api / bare}


# -- right-hand sides ------------------------------------------------------------------------------

def rhs_costs(seconds: float, repeats: int) -> Dict[str, float]:
    """Microseconds per call of the plant's and the controllers' right-hand sides at a generic state
    (the plant with its default N = (2, 2) modes, the laws with the paper's gains), and of their
    compiled twins through ctypes when they exist (the laws', the reference closed loop's)."""
    from flexarm.fmus.controller import native_library as controller_library
    from flexarm.fmus.controller.laws import LewisLaw, ProposedLaw
    from flexarm.orchestration.engines.closed_loop import ClosedLoop, configured_slaves
    from flexarm.fmus.plant.arm_model import ArmModel, ArmParameters

    rng = np.random.default_rng(0)
    model = ArmModel(ArmParameters())
    n = model.n_q
    x = model.initial_state(theta=(0.3, -0.2), theta_dot=(0.5, -0.4)) + 1e-3 * rng.standard_normal(2 * n)
    q, qd, tau = x[:n], x[n:], np.array([0.1, -0.05])
    costs = {"ArmModel.derivative": per_call_us(lambda: model.derivative(x, tau), seconds, repeats),
             "ArmModel.mass_and_bias": per_call_us(lambda: model.mass_and_bias(q, qd), seconds, repeats)}
    inputs = tuple(rng.uniform(-0.5, 0.5, 2) for _ in range(5))   # e, e_dot, y_d, y_d_dot, y_d_ddot
    for law in (ProposedLaw(), LewisLaw()):
        z = law.initial_state() + 0.01 * rng.standard_normal(law.n_states)
        name = type(law).__name__
        costs[f"{name}.torque_and_derivative"] = per_call_us(
            lambda: law.torque_and_derivative(z, *inputs), seconds, repeats)
        native = controller_library.compiled(law)
        if native is not None:
            costs[f"{name}.torque_and_derivative, C"] = per_call_us(
                lambda: native.torque_and_derivative(z, *inputs), seconds, repeats)
    loop = ClosedLoop(configured_slaves(REFERENCE))
    if loop.compiled is not None:
        s, mode = loop.s0 + 1e-3 * rng.standard_normal(loop.s0.size), loop.initial_mode(0.0, loop.s0)
        costs["ClosedLoop.derivative, C (reference)"] = per_call_us(lambda: loop.derivative(0.1, s, mode),
                                                                    seconds, repeats)
    return costs


# -- profile -----------------------------------------------------------------------------------------

_FMU_PACKAGE = re.compile(r"flexarm_(?P<model>[A-Za-z0-9]+?)_\d+_\d+_\d+[/\\]")


def _cumulative(stats, file_end: str, function: str, callers_in: Optional[str] = None) -> float:
    """Cumulative seconds of `function` in files ending with `file_end`; with `callers_in`, only
    the part called from files ending with that."""
    total = 0.0
    for (file, _, name), (_, _, _, cumulative, callers) in stats.items():
        if name != function or not file.replace("\\", "/").endswith(file_end):
            continue
        if callers_in is None:
            total += cumulative
        else:
            total += sum(c[3] for (caller_file, _, _), c in callers.items()
                         if caller_file.replace("\\", "/").endswith(callers_in))
    return total


def profile_step(scenario: Scenario, fmus, work_dir: Path) -> Dict[str, object]:
    """cProfile of one co-simulation run: the stepping time split into parts (seconds, share of the
    stepping time); set-up and freeing of the instances apart."""
    instance_of = {u.description.coSimulation.modelIdentifier: u.name
                   for u in plan_system(scenario.system(fmus)).units}
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        run = time_run(scenario, fmus, work_dir)
    finally:
        profiler.disable()
    stats = pstats.Stats(profiler).stats
    fmu_steps: Dict[str, float] = {}
    for (file, _, name), (_, _, _, cumulative, _) in stats.items():
        found = _FMU_PACKAGE.search(file)
        if name == "do_step" and found and file.endswith("slave_base.py"):
            instance = instance_of.get(found["model"], found["model"])
            fmu_steps[instance] = fmu_steps.get(instance, 0.0) + cumulative
    loop_file = "orchestration/cosim/master.py"
    do_step = _cumulative(stats, "fmpy/fmi2.py", "fmi2DoStep", loop_file)
    get_set = (_cumulative(stats, "fmpy/fmi2.py", "fmi2GetReal", loop_file)
               + _cumulative(stats, "fmpy/fmi2.py", "fmi2SetReal", loop_file))
    results = _cumulative(stats, "orchestration/engines/runner.py", "row")
    loop = _cumulative(stats, loop_file, "_run")
    total = _cumulative(stats, loop_file, "simulate")
    parts = {f"{instance} doStep": seconds for instance, seconds in sorted(fmu_steps.items())}
    parts["fmpy and FMU binary layer of doStep"] = do_step - sum(fmu_steps.values())
    parts["get/set, output getters included"] = get_set
    parts["results (CSV, metrics)"] = results
    parts["master loop itself"] = loop - do_step - get_set - results
    return {"scenario": scenario.name, "simulated_s": run["t_end"], "status": run["status"],
            "stepping_s": loop, "setup_s": total - loop, "parts_s": parts,
            "parts_share": {k: v / loop for k, v in parts.items()} if loop > 0 else {}}


def monolithic_start(settings: Settings, fmus, work_dir: Path, missing: List[str]) -> Optional[Dict[str, object]]:
    """The monolithic engine over the start of the reference run: the timed run (median of the
    repeats) and a cProfile split of one more; None (with a note in `missing`) without the engine."""
    scenario = replace(REFERENCE, engine="monolithic", stop_time=settings.mono_start_time)
    try:
        run = median_of(settings.repeats, lambda: time_run(scenario, fmus, work_dir), "stepping_s")
    except ConfigurationError as error:
        missing.append(f"monolithic: {error}")
        return None
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        time_run(scenario, fmus, work_dir)
    finally:
        profiler.disable()
    stats = pstats.Stats(profiler).stats
    engine = "orchestration/engines/monolithic.py"
    stepping = _cumulative(stats, engine, "execute")
    parts = {"compiled integration (C, between events)": _cumulative(stats, "orchestration/engines/native_loop.py",
                                                                     "advance"),
             "decisions at events (Python)": _cumulative(stats, engine, "_switch"),
             "rows (CSV, metrics)": _cumulative(stats, "orchestration/engines/runner.py", "row")}
    parts["the rest (the loop in Python; the solver, without the C loop)"] = stepping - sum(parts.values())
    return {**run, "profile": {"stepping_s": stepping, "parts_s": parts,
                               "parts_share": {k: v / stepping for k, v in parts.items()} if stepping > 0 else {}}}


# -- FMU state ---------------------------------------------------------------------------------------

def state_roundtrip_us(fmus, seconds: float, repeats: int) -> float:
    """Microseconds of fmi2GetFMUstate + fmi2SetFMUstate (+ fmi2FreeFMUstate) of the plant FMU, after
    initialization and a hundred steps of the reference scenario."""
    def measure(ports: Sequence[master.Port]) -> float:
        for k in range(100):
            for p in ports:
                p.do_step(p.component, k * REFERENCE.step, REFERENCE.step, fmi2True)
        plant = next(p.unit.fmu for p in ports if p.unit.name == PLANT)

        def roundtrip():
            state = plant.getFMUstate()
            plant.setFMUstate(state)
            plant.freeFMUstate(state)
        return per_call_us(roundtrip, seconds, repeats)
    return _on_instances(REFERENCE, fmus, measure)


# -- flexarm reproduce -------------------------------------------------------------------------------

def time_reproduce(fmu_dir: Optional[Path], work_dir: Path, missing: List[str]) -> Optional[float]:
    """Wall seconds of ``flexarm reproduce`` in a fresh process, or None (with the reason in `missing`)."""
    import importlib.util
    if importlib.util.find_spec(f"{__package__}.reproduce") is None:
        missing.append("reproduce: the reproduce command is not part of this installation")
        return None
    command = [sys.executable, "-m", f"{__package__}.cli", "reproduce", "--quiet", "--out", str(work_dir / "reproduce")]
    if fmu_dir is not None:
        command += ["--fmus", str(fmu_dir)]
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        missing.append(f"reproduce: exit status {done.returncode}: {last}")
        return None
    return seconds


# -- the whole bench --------------------------------------------------------------------------------

def _reference(runs: List[Dict[str, object]]) -> Optional[float]:
    return next((r["s_per_sim_s"] for r in runs if r["role"] == "scenario" and r["scenario"] == REFERENCE.name),
                None)


def sweep_throughputs(fmus) -> Dict[str, float]:
    """Runs per minute of `flexarm sweep` on local Dask clusters of 1 and 2 workers, and their ratio."""
    from flexarm.orchestration.studies.sweep import sweep_throughput  # imports Dask: only when asked for
    one, two = (sweep_throughput(n, fmus=fmus) for n in (1, 2))
    return {"1_worker": one, "2_workers": two, "ratio": two / one}


def run_bench(settings: Settings, fmu_dir: Optional[Path] = None, reproduce: bool = False, long: bool = False,
              say: Callable[[str], None] = lambda line: None, sweep: bool = False) -> Dict[str, object]:
    """Every measurement of the module docstring; the JSON-ready report."""
    fmus = find_fmus(fmu_dir)
    missing: List[str] = []
    with tempfile.TemporaryDirectory(prefix="flexarm_bench_") as work:
        work_dir = Path(work)
        say("stand-in FMUs")
        stand_ins = find_fmus(stand_in_dir(build_stand_ins(work_dir / "stand_in_build"), work_dir / "stand_ins"))
        runs: Dict[str, List[Dict[str, object]]] = {}
        for engine in ("cosim", "monolithic"):
            say(f"{engine} runs")
            runs[engine] = engine_runs(engine, settings, fmus, work_dir, missing)
        say("master overhead")
        overhead = {"stand_ins": master_overhead(REFERENCE, stand_ins, settings.overhead_steps, settings.repeats,
                                                 work_dir),
                    "project": master_overhead(REFERENCE, fmus, round(settings.overhead_time / REFERENCE.step),
                                               settings.repeats, work_dir)}
        say("right-hand sides")
        rhs = rhs_costs(settings.rhs_seconds, settings.repeats)
        say("monolithic start")
        mono_start = monolithic_start(settings, fmus, work_dir, missing)
        say("FMU state")
        roundtrip = state_roundtrip_us(fmus, settings.rhs_seconds, settings.repeats)
        say("profile")
        profile = profile_step(replace(REFERENCE, stop_time=settings.profile_time), fmus, work_dir)
        reproduce_s = time_reproduce(fmu_dir, work_dir, missing) if reproduce else None
    mono, cosim = _reference(runs["monolithic"]), _reference(runs["cosim"])
    report = {
        "machine": machine(),
        "settings": {**asdict(settings), "reference": REFERENCE.name, "step": REFERENCE.step,
                     "master": REFERENCE.master},
        "mono_s_per_sim_s": mono,
        "cosim_s_per_sim_s": cosim,
        "cosim_over_mono": cosim / mono if mono and cosim else None,
        "mono_start_s_per_sim_s": mono_start["s_per_sim_s"] if mono_start else None,
        "state_roundtrip_us": roundtrip,
        "overhead_over_bare_fmpy": {name: o["master_over_bare"] for name, o in overhead.items()},
        "rhs_us": rhs,
        "runs": runs,
        "overhead": overhead,
        "profile": profile,
        "mono_start": mono_start,
        "missing": missing,
    }
    if reproduce:
        report["reproduce_s"] = reproduce_s
    if long:
        report["long_runs"] = long_runs(fmus, say)
    if sweep:
        say("sweep throughput")
        report["sweep_runs_per_min"] = sweep_throughputs(fmus)
    return report


def _g(value, digits: int = 3) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}g}"


def format_report(report: Dict[str, object]) -> str:
    """The report as the tables printed by ``flexarm bench``."""
    m, s = report["machine"], report["settings"]
    lines = [f"machine: {m['cpu_count']} CPUs {m['machine']}, Python {m['python']}, numpy {m['numpy']}, "
             f"fmpy {m['fmpy']}, pythonfmu {m['pythonfmu']}",
             f"median of {s['repeats']} repeat(s); step {s['step']:g} s, {s['master']} master; "
             f"reference {s['reference']}", "",
             f"{'run':<26} {'engine':<10} {'stop s':>7} {'step s':>7} {'status':<10} {'t_end s':>8} "
             f"{'setup s':>8} {'us/step':>9} {'s/sim s':>8}"]
    for engine_runs_ in report["runs"].values():
        for r in engine_runs_:
            label = r["scenario"] if r["role"] == "scenario" else f"  {r['role']}"
            lines.append(f"{label:<26} {r['engine']:<10} {r['stop_time']:>7g} {r['step']:>7g} {r['status']:<10} "
                         f"{r['t_end']:>8g} {_g(r['setup_s']):>8} {_g(r['us_per_step']):>9} "
                         f"{_g(r['s_per_sim_s']):>8}")
    lines += ["", f"mono s/sim s {_g(report['mono_s_per_sim_s'])}, cosim s/sim s {_g(report['cosim_s_per_sim_s'])}, "
                  f"cosim/mono {_g(report['cosim_over_mono'])}"]
    start = report["mono_start"]
    if start:
        lines += [f"monolithic over the first {_g(start['stop_time'])} s ({start['status']}, {start['macro_steps']} "
                  f"solver steps): {_g(start['s_per_sim_s'])} s/sim s, profiled:"]
        lines += [f"  {part:<62} {_g(seconds):>8} s {100 * start['profile']['parts_share'].get(part, 0.0):5.1f} %"
                  for part, seconds in start["profile"]["parts_s"].items()]
    lines += [f"plant FMU state, fmi2GetFMUstate + fmi2SetFMUstate: {_g(report['state_roundtrip_us'])} us", "",
              f"{'master overhead per step':<26} {'steps':>6} {'master us':>10} {'bare fmpy us':>13} "
              f"{'fmpy API us':>12} {'master/bare':>12}"]
    for name, o in report["overhead"].items():
        lines.append(f"{name:<26} {o['steps']:>6} {_g(o['master_us_per_step']):>10} "
                     f"{_g(o['bare_fmpy_us_per_step']):>13} {_g(o['fmpy_api_us_per_step']):>12} "
                     f"{_g(o['master_over_bare']):>12}")
    lines += ["", "right-hand side, us per call"]
    lines += [f"  {name:<44} {_g(us):>8}" for name, us in report["rhs_us"].items()]
    p = report["profile"]
    lines += ["", f"profile of {p['scenario']} to t={p['simulated_s']:g} s ({p['status']}) under cProfile: "
                  f"stepping {_g(p['stepping_s'])} s, set-up and freeing {_g(p['setup_s'])} s"]
    lines += [f"  {part:<44} {_g(seconds):>8} s {100 * p['parts_share'].get(part, 0.0):5.1f} %"
              for part, seconds in p["parts_s"].items()]
    if "reproduce_s" in report:
        lines += ["", f"flexarm reproduce: {_g(report['reproduce_s'])} s"]
    if "sweep_runs_per_min" in report:
        t = report["sweep_runs_per_min"]
        lines += ["", f"flexarm sweep: {_g(t['1_worker'])} runs/min with 1 worker, {_g(t['2_workers'])} with 2 "
                      f"(ratio {_g(t['ratio'])})"]
    if "long_runs" in report:
        lines += ["", format_long_runs(report["long_runs"])]
    if report["missing"]:
        lines += ["", "not measured:"] + [f"  {item}" for item in report["missing"]]
    return "\n".join(lines)
