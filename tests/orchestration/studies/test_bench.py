"""``flexarm bench --quick``: the report has every figure, each a sane number (timings are not asserted)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from flexarm.orchestration.studies.bench import REFERENCE, median_of, per_call_us

REPO = Path(__file__).resolve().parents[3]


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


@pytest.fixture(scope="module")
def quick_bench(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    fmus = Path(next(iter(fmu_dir.values()))).parent
    done = subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", "bench", "--quick", "--fmus", str(fmus),
                           "--json", str(out)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(out.read_text()), done.stdout


def test_report_has_every_figure(quick_bench):
    report, _ = quick_bench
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
    assert all(_positive(v) for v in report["overhead_over_bare_fmpy"].values())
    assert {"ArmModel.derivative", "ArmModel.mass_and_bias", "ProposedLaw.torque_and_derivative",
            "LewisLaw.torque_and_derivative"} <= set(report["rhs_us"])
    assert all(_positive(v) for v in report["rhs_us"].values())
    assert _positive(report["state_roundtrip_us"])
    start = report["mono_start"]
    if start is not None:                       # the monolithic engine over the start, with its profile split
        assert start["status"] == "completed" and start["stop_time"] > report["settings"]["stop_time"]
        assert report["mono_start_s_per_sim_s"] == start["s_per_sim_s"] and _positive(start["s_per_sim_s"])
        assert sum(start["profile"]["parts_s"].values()) == pytest.approx(start["profile"]["stepping_s"])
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


def test_overhead_and_profile_are_consistent(quick_bench):
    report, stdout = quick_bench
    for overhead in report["overhead"].values():
        assert overhead["status"] == "completed"
        for key in ("master_us_per_step", "bare_fmpy_us_per_step", "fmpy_api_us_per_step"):
            assert _positive(overhead[key]), key
        assert overhead["master_over_bare"] == pytest.approx(
            overhead["master_us_per_step"] / overhead["bare_fmpy_us_per_step"])
    profile = report["profile"]
    parts = profile["parts_s"]
    assert {"plant doStep", "controller doStep", "trajectory doStep", "master loop itself"} <= set(parts)
    assert all(seconds >= 0 for seconds in parts.values())
    assert sum(parts.values()) == pytest.approx(profile["stepping_s"])
    assert "master overhead per step" in stdout and "plant doStep" in stdout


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
    assert rates["1_worker"] > 0 and rates["2_workers"] > 0
    assert math.isclose(rates["ratio"], rates["2_workers"] / rates["1_worker"])
