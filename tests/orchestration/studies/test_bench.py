"""``flexarm bench``: the report has every figure, each a sane number; the loops it times do the work
they stand for. No timing is held to a bound or compared with another (the machine is noisy)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from flexarm.orchestration.cosim import master
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.studies.bench.overhead import bare_fmpy_seconds, fmpy_api_seconds, on_instances
from flexarm.orchestration.studies.bench.profiling import cumulative_time
from flexarm.orchestration.studies.bench.run import QUICK, REFERENCE
from flexarm.orchestration.studies.bench.timing import median_of, per_call_us

REPO = Path(__file__).resolve().parents[3]


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


@pytest.fixture(scope="module")
def quick_bench(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    spec = out.parent / "tiny.toml"
    spec.write_text('[base]\ncase = 1\ncontroller = "proposed"\nalpha = 0.0\nstop_time = 0.002\n'
                    '[[grid]]\n"controller.seed" = [1, 2]\n')
    fmus = Path(next(iter(fmu_dir.values()))).parent
    done = subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", "bench", "--quick", "--fmus", str(fmus),
                           "--json", str(out), "--sweep-spec", str(spec)], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(out.read_text()), done.stdout


def test_report_has_every_figure(quick_bench):
    report, stdout = quick_bench
    for key in ("mono_s_per_sim_s", "cosim_s_per_sim_s", "cosim_over_mono", "overhead_over_bare_fmpy", "rhs_us",
                "mono_start_s_per_sim_s", "state_roundtrip_us"):
        assert key in report, key
    assert "reproduce_s" not in report          # only with --reproduce
    assert _positive(report["cosim_s_per_sim_s"])
    if report["mono_s_per_sim_s"] is None:      # a missing engine is reported, not faked
        assert report["cosim_over_mono"] is None
        assert any(item.startswith("monolithic:") for item in report["missing"])
    else:
        assert _positive(report["mono_s_per_sim_s"]) and _positive(report["cosim_over_mono"])
    assert set(report["overhead_over_bare_fmpy"]) == {"stand_ins", "project"}
    assert _positive(report["implicit_over_gauss_seidel"])
    assert all(_positive(v) for v in report["overhead_over_bare_fmpy"].values())
    assert {"ArmModel.derivative", "ArmModel.mass_and_bias", "ProposedLaw.torque_and_derivative",
            "LewisLaw.torque_and_derivative"} <= set(report["rhs_us"])
    assert all(_positive(v) for v in report["rhs_us"].values())
    assert _positive(report["state_roundtrip_us"])
    start = report["mono_start"]
    if start is not None:                       # the monolithic engine over the start, with its profile split
        assert start["status"] == "completed" and start["stop_time"] > report["settings"]["stop_time"]
        assert report["mono_start_s_per_sim_s"] == start["s_per_sim_s"] and _positive(start["s_per_sim_s"])
        assert all(0 <= seconds <= start["profile"]["stepping_s"]
                   for seconds in list(start["profile"]["parts_s"].values())[:-1])
        assert sum(start["profile"]["parts_s"].values()) == pytest.approx(start["profile"]["stepping_s"])
    sweep = report["sweep_spec"]                # the tiny sweep of the fixture, timed in its own process
    assert sweep["workers"] == 2 and _positive(sweep["wall_s"]) and "flexarm sweep tiny.toml" in stdout
    machine = report["machine"]
    assert machine["cpu_count"] >= 1 and machine["python"] and machine["numpy"] and machine["fmpy"]


def test_runs_cover_the_scenarios_and_the_scaling(quick_bench):
    report, _ = quick_bench
    runs = report["runs"]["cosim"]
    scenarios = {r["scenario"] for r in runs if r["role"] == "scenario"}
    assert REFERENCE.name in scenarios and len(scenarios) == 2
    scaling = [r for r in runs if r["role"] != "scenario"]
    stop_times = sorted(r["stop_time"] for r in runs if r["scenario"] == REFERENCE.name and r["step"] == REFERENCE.step)
    assert stop_times == pytest.approx([stop_times[0], 2 * stop_times[0], 4 * stop_times[0]])
    assert sorted(r["step"] for r in scaling if r["role"].startswith("step")) == pytest.approx(
        [0.5 * REFERENCE.step, 2 * REFERENCE.step])
    for r in runs:
        assert r["macro_steps"] == round(r["t_end"] / r["step"])
        assert _positive(r["setup_s"]) and _positive(r["s_per_sim_s"]) and _positive(r["us_per_step"])
        # the loop's thread cannot use more CPU time than the wall time that passed
        assert 0 < r["cpu_s_per_sim_s"] <= r["s_per_sim_s"] * (1 + 1e-6)
    assert all(r["master"] == "gauss-seidel" for r in runs)  # the speed figures are stated for Gauss-Seidel


def test_overhead_and_profile_are_consistent(quick_bench):
    report, stdout = quick_bench
    overhead = report["overhead"]
    assert overhead["stand_ins"]["steps"] == QUICK.overhead_steps
    assert overhead["project"]["steps"] == round(QUICK.overhead_time / REFERENCE.step)
    for o in overhead.values():
        assert o["status"] == "completed"
        for key in ("master_us_per_step", "bare_fmpy_us_per_step", "fmpy_api_us_per_step", "master_over_bare"):
            assert _positive(o[key]), key
    implicit = report["implicit"]
    assert implicit["status"] == {"gauss-seidel": "completed", "implicit": "completed"}
    assert _positive(implicit["implicit_over_gauss_seidel"])
    # every step steps the plant and the controller at least once; the first one also differentiates
    assert implicit["holder_steps_per_step"] > 1.0 and implicit["follower_steps_per_step"] >= 1.0
    assert implicit["evaluations_per_step"] > 0 and 0.0 <= implicit["state_share"] < 1.0
    # every step saves the plant's and the controller's state and most restore one: the loaders serve
    # them in C, Python only takes a snapshot when something it answered may have changed the state
    assert implicit["python_state_calls_per_step"] < 0.5
    assert "implicit/gauss-seidel" in stdout
    profile = report["profile"]
    assert profile["status"] == "completed" and profile["simulated_s"] == pytest.approx(QUICK.profile_time)
    assert profile["setup_s"] >= 0             # the stepping loop is a part of the whole simulate call
    parts = profile["parts_s"]
    assert {"plant doStep in Python", "controller doStep in Python", "trajectory doStep in Python",
            "doStep in the loaders' fast path (C) and fmpy's layer", "master loop itself",
            "Gauss-Seidel steps in C (FMUs' C, loaders, loop)"} <= set(parts)
    # Each part is a share of the stepping time: none negative (a part counted twice would make the
    # remainders "binary layer" or "master loop itself" negative), none above the whole.
    assert all(0 <= seconds <= profile["stepping_s"] for seconds in parts.values()), parts
    fmu_steps = sum(seconds for part, seconds in parts.items() if part.endswith(" doStep in Python"))
    assert fmu_steps <= profile["stepping_s"]
    assert "master overhead per step" in stdout and "plant doStep in Python" in stdout


class _Rows:
    """A `master.RowSink` keeping every row."""

    def __init__(self):
        self.rows = []

    def begin(self, columns, constants):
        self.columns = list(columns)

    def row(self, t, values):
        self.rows.append((t, list(values)))


@pytest.mark.parametrize("loop", [bare_fmpy_seconds, fmpy_api_seconds])
def test_bare_loops_compute_what_the_master_computes(fmu_dir, loop):
    """The loops the master's cost is measured against make its calls with its values: after n steps
    of the reference scenario on fresh instances, the output row is the master's, bit for bit."""
    n_steps, h = 20, REFERENCE.step
    scenario = replace(REFERENCE, stop_time=n_steps * h)
    sink = _Rows()
    outcome = master.simulate(plan_system(scenario.system(fmu_dir)), master="gauss-seidel",
                              stop_time=scenario.stop_time, step=h, output_interval=None, sink=sink,
                              progress=NoProgress(), stop=master.StopRequest())
    assert outcome.status == "completed" and sink.rows[-1][0] == pytest.approx(n_steps * h)
    row = on_instances(scenario, fmu_dir, lambda ports: (loop(ports, h, n_steps), list(ports[0].row))[1])
    assert row == sink.rows[-1][1]
    assert row != sink.rows[0][1]              # the loop moved: the comparison is not of start values


def test_cumulative_times_keep_the_calls_from_the_named_caller():
    """pstats entries: (file, line, function) -> (calls, primitive calls, own s, cumulative s, callers)."""
    master_py, runner_py = "/x/flexarm/orchestration/cosim/master.py", "C:\\y\\orchestration\\engines\\runner.py"
    stats = {
        ("/site/fmpy/fmi2.py", 10, "fmi2DoStep"): (5, 5, 0.1, 0.9, {(master_py, 1, "_run"): (3, 3, 0.1, 0.6),
                                                                   (runner_py, 2, "row"): (2, 2, 0.0, 0.3)}),
        ("/other/fmi2.py", 1, "fmi2DoStep"): (1, 1, 0.0, 5.0, {(master_py, 1, "_run"): (1, 1, 0.0, 5.0)}),
        ("/site/fmpy/fmi2.py", 20, "fmi2GetReal"): (1, 1, 0.0, 7.0, {(master_py, 1, "_run"): (1, 1, 0.0, 7.0)}),
    }
    assert cumulative_time(stats, "fmpy/fmi2.py", "fmi2DoStep") == pytest.approx(0.9)
    assert cumulative_time(stats, "fmpy/fmi2.py", "fmi2DoStep", "orchestration/cosim/master.py") == pytest.approx(0.6)
    assert cumulative_time(stats, "fmpy/fmi2.py", "fmi2DoStep", "orchestration/engines/runner.py") == pytest.approx(0.3)
    assert cumulative_time(stats, "fmpy/fmi2.py", "fmi2SetReal") == 0.0


def test_median_of_keeps_the_median_run():
    values = iter([3.0, 1.0, 2.0])
    chosen = median_of(3, lambda: {"t": next(values), "tag": "run"}, "t")
    assert chosen["t"] == 2.0 and chosen["t_repeats"] == [1.0, 2.0, 3.0] and chosen["tag"] == "run"


def test_per_call_time_is_positive():
    assert _positive(per_call_us(lambda: sum(range(100)), seconds=0.001, repeats=3))


@pytest.mark.slow
@pytest.mark.dask
def test_sweep_throughput_with_one_and_two_workers(fmu_dir):
    from flexarm.orchestration.studies.bench import sweep_throughputs
    rates = sweep_throughputs(fmu_dir)
    assert rates["1_worker"] > 0 and rates["2_workers"] > 0 and set(rates) == {"1_worker", "2_workers", "ratio"}
