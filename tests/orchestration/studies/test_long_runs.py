"""The checks of ``flexarm bench --long`` on short runs: bounded weights, flat memory, streamed metrics and
the energy of the free, undamped arm."""
from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm.orchestration.engines.metrics import ExactSum, LoopMetrics, TailMax
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.engines.scenarios import make_scenario, paper_scenarios
from flexarm.orchestration.packaging.stand_ins import stand_in_dir
from flexarm.orchestration.studies.long_runs import (
    CHECKPOINT_FRACTIONS,
    ENERGY_TOLERANCES,
    closed_loop_check,
    fmu_energy_drift,
    model_energy_drift,
)

#: Relative energy drift allowed over the short runs here (the integrators' tolerances are 1e-4 and tighter).
ENERGY_DRIFT = 1e-4


def test_stand_in_loop_stays_bounded_with_flat_memory(loop_fmus, tmp_path):
    fmus = find_fmus(stand_in_dir(loop_fmus, tmp_path / "fmus"))
    report = closed_loop_check(make_scenario(1, "proposed", step=2e-3), fmus, tmp_path, stop_time=10.0)
    assert report["status"] == "completed" and report["bounded_over_screen_time"]
    assert report["rows"] == 101                      # every 0.1 s, streamed to the CSV
    assert [s["t"] for s in report["samples"]] == pytest.approx([f * 10.0 for f in CHECKPOINT_FRACTIONS])
    peaks = [s["W_norm"] for s in report["samples"]]
    assert peaks == sorted(peaks) and peaks[-1] > 0  # a running maximum
    assert report["weight_growth"]["V_norm"] == 0.0   # the stand-in's V_norm stays 0
    assert report["weight_growth"]["W_norm"] == pytest.approx(peaks[-1] / peaks[-2] - 1)
    assert report["memory_flat"], report["rss_growth_mb"]


@pytest.mark.parametrize("scenario", paper_scenarios(), ids=lambda s: s.name)
def test_every_paper_scenario_gets_a_report(fmu_dir, tmp_path, scenario):
    report = closed_loop_check(scenario, fmu_dir, tmp_path, stop_time=0.01)
    assert report["status"] in ("completed", "diverged") and 0 < report["t_end"] <= 0.01
    assert report["bounded_over_screen_time"] == (report["t_end"] >= report["screen_time"])
    assert math.isfinite(report["rss_growth_mb"]) and report["samples"][-1]["t"] == report["t_end"]
    assert report["metrics"]["rms_output_error"] is not None


def test_free_undamped_arm_keeps_its_energy(fmu_dir):
    """With the default tolerances the drift stays below them over a short run; with the tight ones it
    shrinks with the tolerance (what is left at the default is the integrator's, not the model's)."""
    drifts = {name: (model_energy_drift(duration=2.0, tolerances=tolerances),
                     fmu_energy_drift(fmu_dir["FlexibleArm"], duration=0.5, tolerances=tolerances))
              for name, tolerances in ENERGY_TOLERANCES.items()}
    for runs in drifts.values():
        for drift in runs:
            assert 0 < drift["relative_drift"] < ENERGY_DRIFT
            samples = [s["relative_drift"] for s in drift["samples"]]
            assert len(samples) == len(CHECKPOINT_FRACTIONS) and samples == sorted(samples)
        model, fmu = runs                # the FMU's start values are the integrator's defaults
        assert (model["rtol"], model["atol"]) == (fmu["rtol"], fmu["atol"])
    tight_model = drifts["tight"][0]
    assert {"rtol": tight_model["rtol"], "atol": tight_model["atol"]} == ENERGY_TOLERANCES["tight"]
    for default, tight in zip(drifts["default"], drifts["tight"]):
        assert tight["relative_drift"] < 1e-3 * default["relative_drift"]


def test_streamed_metrics_equal_their_definitions_in_bounded_memory():
    rng = np.random.default_rng(1)
    time = np.arange(20000) * 1e-3
    e = np.exp(-time) * np.sin(40 * time) + 1e-3 * rng.standard_normal(time.size)   # a settling error
    metrics = LoopMetrics(["controller.e[1]"], {})
    for t, value in zip(time, e):
        metrics.add(float(t), [float(value)])
    result = metrics.result()
    assert result["rms_output_error"][0] == math.sqrt(math.fsum(e ** 2) / e.size)
    assert result["tail_max_output_error"][0] == np.max(np.abs(e[time >= 0.75 * time[-1]]))
    assert len(metrics._tail_e[0]._candidates) < 100    # not the 5000 rows of the tail

    tail = TailMax()
    for t, value in enumerate([3.0, 1.0, 2.0, 0.5]):
        tail.add(float(t), value, window_start=t / 2)
    assert tail.value() == 2.0

    values = [1e16, 1.0, -1e16, 1e-3] * 1000
    total = ExactSum()
    for value in values:
        total.add(value)
    assert total.value() == math.fsum(values) != sum(values)
