"""The bench's report as the tables ``flexarm bench`` prints (`format_report`)."""
from __future__ import annotations

import math
from typing import Any, Dict

from flexarm.orchestration.studies.long_runs import format_long_runs


def _g(value, digits: int = 3) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}g}"


def format_report(report: Dict[str, Any]) -> str:
    """The report as the tables printed by ``flexarm bench``."""
    m, s = report["machine"], report["settings"]
    lines = [f"machine: {m['cpu_count']} CPUs {m['machine']}, Python {m['python']}, numpy {m['numpy']}, "
             f"fmpy {m['fmpy']}, pythonfmu {m['pythonfmu']}",
             f"median of {s['repeats']} repeat(s); step {s['step']:g} s, {s['master']} master; "
             f"reference {s['reference']}", "",
             f"{'run':<26} {'engine':<10} {'stop s':>7} {'step s':>7} {'status':<10} {'t_end s':>8} "
             f"{'setup s':>8} {'us/step':>9} {'s/sim s':>8} {'cpu s/sim s':>11}"]
    for engine_runs_ in report["runs"].values():
        for r in engine_runs_:
            label = r["scenario"] if r["role"] == "scenario" else f"  {r['role']}"
            lines.append(f"{label:<26} {r['engine']:<10} {r['stop_time']:>7g} {r['step']:>7g} {r['status']:<10} "
                         f"{r['t_end']:>8g} {_g(r['setup_s']):>8} {_g(r['us_per_step']):>9} "
                         f"{_g(r['s_per_sim_s']):>8} {_g(r['cpu_s_per_sim_s']):>11}")
    lines += ["", f"mono s/sim s {_g(report['mono_s_per_sim_s'])}, cosim s/sim s {_g(report['cosim_s_per_sim_s'])}, "
                  f"cosim/mono {_g(report['cosim_over_mono'])}"]
    start = report["mono_start"]
    if start:
        lines += [f"monolithic over the first {_g(start['stop_time'])} s ({start['status']}, {start['macro_steps']} "
                  f"solver steps): {_g(start['s_per_sim_s'])} s/sim s, CPU {_g(start['cpu_s_per_sim_s'])} s/sim s, "
                  f"profiled:"]
        lines += [f"  {part:<62} {_g(seconds):>8} s {100 * start['profile']['parts_share'].get(part, 0.0):5.1f} %"
                  for part, seconds in start["profile"]["parts_s"].items()]
    lines += [f"plant FMU state, fmi2GetFMUstate + fmi2SetFMUstate: {_g(report['state_roundtrip_us'])} us", "",
              f"{'master overhead per step':<26} {'steps':>6} {'master us':>10} {'bare fmpy us':>13} "
              f"{'fmpy API us':>12} {'master/bare':>12}"]
    for name, o in report["overhead"].items():
        lines.append(f"{name:<26} {o['steps']:>6} {_g(o['master_us_per_step']):>10} "
                     f"{_g(o['bare_fmpy_us_per_step']):>13} {_g(o['fmpy_api_us_per_step']):>12} "
                     f"{_g(o['master_over_bare']):>12}")
    i = report["implicit"]
    lines += ["", f"implicit master on {i['scenario']}, {i['steps']} steps: {_g(i['implicit_us_per_step'])} us/step, "
                  f"Gauss-Seidel {_g(i['gauss_seidel_us_per_step'])} us/step: implicit/gauss-seidel "
                  f"{_g(i['implicit_over_gauss_seidel'])}; per step {_g(i['holder_steps_per_step'])} plant steps, "
                  f"{_g(i['follower_steps_per_step'])} controller steps, {_g(i['evaluations_per_step'])} controller "
                  f"evaluations; the FMUs' Python state code {100 * (i['state_share'] or 0.0):.0f} % of its stepping time "
                  f"({_g(i['python_state_calls_per_step'])} calls per step, the rest served by the loaders)"]
    lines += ["", "right-hand side, us per call"]
    lines += [f"  {name:<44} {_g(us):>8}" for name, us in report["rhs_us"].items()]
    p = report["profile"]
    lines += ["", f"profile of {p['scenario']} to t={p['simulated_s']:g} s ({p['status']}) under cProfile: "
                  f"stepping {_g(p['stepping_s'])} s, set-up and freeing {_g(p['setup_s'])} s"]
    lines += [f"  {part:<56} {_g(seconds):>8} s {100 * p['parts_share'].get(part, 0.0):5.1f} %"
              for part, seconds in p["parts_s"].items()]
    if "reproduce_s" in report:
        lines += ["", f"flexarm reproduce: {_g(report['reproduce_s'])} s"]
    if "sweep_spec" in report:
        t = report["sweep_spec"]
        lines += ["", f"flexarm sweep {t['spec']} with {t['workers']} workers: {_g(t['wall_s'])} s"]
    if "sweep_runs_per_min" in report:
        t = report["sweep_runs_per_min"]
        lines += ["", f"flexarm sweep: {_g(t['1_worker'])} runs/min with 1 worker, {_g(t['2_workers'])} with 2 "
                      f"(ratio {_g(t['ratio'])})"]
    if "long_runs" in report:
        lines += ["", format_long_runs(report["long_runs"])]
    if report["missing"]:
        lines += ["", "not measured:"] + [f"  {item}" for item in report["missing"]]
    return "\n".join(lines)
