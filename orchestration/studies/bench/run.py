"""The whole bench (`run_bench`, its settings `FULL` and `QUICK`): the engine runs and their scaling,
the master overhead, the right-hand sides, the profile and, when asked for, ``flexarm reproduce``,
the long runs and the sweep throughput; a JSON-ready report."""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.stand_ins import build_stand_ins, stand_in_dir
from flexarm.orchestration.studies.bench.fmu_state import state_roundtrip_us
from flexarm.orchestration.studies.bench.implicit import GAUSS_SEIDEL, implicit_cost
from flexarm.orchestration.studies.bench.monolithic_start import monolithic_start
from flexarm.orchestration.studies.bench.overhead import master_overhead
from flexarm.orchestration.studies.bench.profiling import profile_step
from flexarm.orchestration.studies.bench.timing import machine, median_of, per_call_us, time_run
from flexarm.orchestration.studies.long_runs import long_runs


@dataclass(frozen=True)
class Settings:
    stop_time: float            # s, reference scenario (the scaling runs go to 4x)
    diverging_stop_time: float  # s, stop time of the diverging scenario, if it does not diverge
    overhead_steps: int         # communication steps of the stand-in overhead runs
    overhead_time: float        # s, simulated time of the project-FMU overhead runs
    implicit_time: float        # s, simulated time of the implicit master's cost runs
    profile_time: float         # s, simulated time of the profiled run
    rhs_seconds: float          # s, least time per repeat of a right-hand-side timing
    repeats: int
    mono_start_time: float      # s, simulated time of the monolithic run over the start


FULL = Settings(stop_time=0.1, diverging_stop_time=1.0, overhead_steps=2000, overhead_time=0.02,
                implicit_time=0.05, profile_time=0.05, rhs_seconds=0.2, repeats=3, mono_start_time=2.0)
QUICK = Settings(stop_time=0.004, diverging_stop_time=0.1, overhead_steps=200, overhead_time=0.002,
                 implicit_time=0.002, profile_time=0.004, rhs_seconds=0.02, repeats=1, mono_start_time=0.2)

#: The reference scenario runs its whole stop time; the other diverges early (case 1 with the tip output).
#: Both with the Gauss-Seidel master, the explicit master that the speed figures are stated for (the
#: implicit master is timed against it by `implicit_cost`).
REFERENCE = make_scenario(1, "proposed", 0.0, master=GAUSS_SEIDEL)
DIVERGING = make_scenario(1, "proposed", 1.0, master=GAUSS_SEIDEL)
SCENARIOS = (REFERENCE, DIVERGING)
STOP_TIME_FACTORS = (1, 2, 4)
STEP_FACTORS = (2.0, 1.0, 0.5)
#: The module of ``flexarm reproduce`` and the one ``python -m`` runs as the ``flexarm`` command (by
#: name: the bench runs the command in a fresh process and imports neither).
REPRODUCE_MODULE = "flexarm.orchestration.studies.reproduce"
COMMAND_MODULE = "flexarm.orchestration.cli"
#: Workers of the timed sweep (``--sweep-spec``): the two CPUs the speed figures are stated for.
SWEEP_WORKERS = 2


def engine_runs(engine: str, settings: Settings, fmus, work_dir: Path, missing: List[str]) -> List[Dict[str, Any]]:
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


def rhs_costs(seconds: float, repeats: int) -> Dict[str, float]:
    """Microseconds per call of the plant's and the controllers' right-hand sides at a generic state
    (the plant with its default N = (2, 2) modes, the laws with the paper's gains), and of their
    compiled twins through ctypes when they exist (the laws', the reference closed loop's)."""
    from flexarm.fmus.controller import native_library as controller_library
    from flexarm.fmus.controller.laws import LewisLaw, ProposedLaw
    from flexarm.fmus.plant.arm_model import ArmModel, ArmParameters
    from flexarm.orchestration.engines.closed_loop import ClosedLoop, configured_slaves

    rng = np.random.default_rng(0)
    model = ArmModel(ArmParameters())
    n = model.n_q
    x = model.initial_state(theta=(0.3, -0.2), theta_dot=(0.5, -0.4)) + 1e-3 * rng.standard_normal(2 * n)
    q, qd, tau = x[:n], x[n:], np.array([0.1, -0.05])
    costs = {"ArmModel.derivative": per_call_us(lambda: model.derivative(x, tau), seconds, repeats),
             "ArmModel.mass_and_bias": per_call_us(lambda: model.mass_and_bias(q, qd), seconds, repeats)}
    e, e_dot, y_d, y_d_dot, y_d_ddot = (rng.uniform(-0.5, 0.5, 2) for _ in range(5))
    inputs = (e, e_dot, y_d, y_d_dot, y_d_ddot)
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


def _time_command(arguments: List[str], label: str, missing: List[str]) -> Optional[float]:
    """Wall seconds of ``flexarm ARGUMENTS`` in a fresh process, or None (the reason, under `label`, in
    `missing`)."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", COMMAND_MODULE, *arguments], capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        missing.append(f"{label}: exit status {done.returncode}: {last}")
        return None
    return seconds


def time_reproduce(fmu_dir: Optional[Path], work_dir: Path, missing: List[str]) -> Optional[float]:
    """Wall seconds of ``flexarm reproduce`` in a fresh process, or None (with the reason in `missing`)."""
    import importlib.util
    if importlib.util.find_spec(REPRODUCE_MODULE) is None:
        missing.append("reproduce: the reproduce command is not part of this installation")
        return None
    fmus = ["--fmus", str(fmu_dir)] if fmu_dir is not None else []
    return _time_command(["reproduce", "--quiet", "--out", str(work_dir / "reproduce"), *fmus], "reproduce", missing)


def time_sweep(spec: Path, fmu_dir: Optional[Path], work_dir: Path, missing: List[str]) -> Optional[float]:
    """Wall seconds of ``flexarm sweep SPEC`` on a local cluster of `SWEEP_WORKERS` workers, in a fresh
    process, or None (with the reason in `missing`)."""
    if not spec.is_file():
        missing.append(f"sweep: no spec {spec}")
        return None
    fmus = ["--fmus", str(fmu_dir)] if fmu_dir is not None else []
    return _time_command(["sweep", str(spec), "--out", str(work_dir / "sweep"), "--workers", str(SWEEP_WORKERS),
                          *fmus], f"sweep {spec.name}", missing)


def _reference(runs: List[Dict[str, Any]]) -> Optional[float]:
    return next((r["s_per_sim_s"] for r in runs if r["role"] == "scenario" and r["scenario"] == REFERENCE.name),
                None)


def sweep_throughputs(fmus) -> Dict[str, float]:
    """Runs per minute of `flexarm sweep` on local Dask clusters of 1 and 2 workers, and their ratio."""
    from flexarm.orchestration.studies.sweep import sweep_throughput  # imports Dask: only when asked for
    one, two = (sweep_throughput(n, fmus=fmus) for n in (1, 2))
    return {"1_worker": one, "2_workers": two, "ratio": two / one}


def run_bench(settings: Settings, fmu_dir: Optional[Path] = None, reproduce: bool = False, long: bool = False,
              say: Callable[[str], None] = lambda line: None, sweep: bool = False,
              sweep_spec: Optional[Path] = None) -> Dict[str, Any]:
    """Every measurement of the module docstring; the JSON-ready report."""
    fmus = find_fmus(fmu_dir)
    missing: List[str] = []
    with tempfile.TemporaryDirectory(prefix="flexarm_bench_") as work:
        work_dir = Path(work)
        say("stand-in FMUs")
        stand_ins = find_fmus(stand_in_dir(build_stand_ins(work_dir / "stand_in_build"), work_dir / "stand_ins"))
        runs: Dict[str, List[Dict[str, Any]]] = {}
        for engine in ("cosim", "monolithic"):
            say(f"{engine} runs")
            runs[engine] = engine_runs(engine, settings, fmus, work_dir, missing)
        say("master overhead")
        overhead = {"stand_ins": master_overhead(REFERENCE, stand_ins, settings.overhead_steps, settings.repeats,
                                                 work_dir),
                    "project": master_overhead(REFERENCE, fmus, round(settings.overhead_time / REFERENCE.step),
                                               settings.repeats, work_dir)}
        say("implicit master")
        implicit = implicit_cost(replace(REFERENCE, stop_time=settings.implicit_time), fmus, settings.repeats,
                                 work_dir)
        say("right-hand sides")
        rhs = rhs_costs(settings.rhs_seconds, settings.repeats)
        say("monolithic start")
        mono_start = monolithic_start(replace(REFERENCE, engine="monolithic", stop_time=settings.mono_start_time),
                                      settings.repeats, fmus, work_dir, missing)
        say("FMU state")
        roundtrip = state_roundtrip_us(REFERENCE, fmus, settings.rhs_seconds, settings.repeats)
        say("profile")
        profile = profile_step(replace(REFERENCE, stop_time=settings.profile_time), fmus, work_dir)
        if reproduce:
            say("flexarm reproduce")
        reproduce_s = time_reproduce(fmu_dir, work_dir, missing) if reproduce else None
        if sweep_spec is not None:
            say(f"flexarm sweep {sweep_spec}")
        sweep_s = time_sweep(sweep_spec, fmu_dir, work_dir, missing) if sweep_spec is not None else None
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
        "implicit_over_gauss_seidel": implicit["implicit_over_gauss_seidel"],
        "rhs_us": rhs,
        "runs": runs,
        "overhead": overhead,
        "implicit": implicit,
        "profile": profile,
        "mono_start": mono_start,
        "missing": missing,
    }
    if reproduce:
        report["reproduce_s"] = reproduce_s
    if sweep_spec is not None:
        report["sweep_spec"] = {"spec": sweep_spec.name, "workers": SWEEP_WORKERS, "wall_s": sweep_s}
    if long:
        report["long_runs"] = long_runs(fmus, say)
    if sweep:
        say("sweep throughput")
        report["sweep_runs_per_min"] = sweep_throughputs(fmus)
    return report
