"""The Gauss-Seidel steps in C (`cosim.native_steps`) make the Python loop's calls: the same results
file byte for byte and the same ending (completed, discarded, non-finite, failed), with the rows
kept up to the last consistent point."""
from __future__ import annotations

import pytest

from flexarm.orchestration.cosim import native_steps
from flexarm.orchestration.engines.runner import METRICS_JSON, RESULTS_CSV, find_fmus, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import COMPLETED, DIVERGED
from flexarm.orchestration.packaging.stand_ins import stand_in_dir

pytestmark = pytest.mark.skipif(native_steps.library() is None, reason="no C compiler for the master's loop")


def _both(scenario, fmus, out, monkeypatch):
    """The run with the C loop and with the Python loop: (metrics, results bytes) of each."""
    made = []
    for label in ("native", "python"):
        if label == "python":
            monkeypatch.setattr(native_steps, "library", lambda: None)
        metrics = run_scenario(scenario, out / label, fmus=fmus)
        made.append((metrics, (out / label / RESULTS_CSV).read_bytes()))
    return made


def _same(native, python):
    for key in ("status", "t_end", "message", "macro_steps", "rms_tip_error", "peak_torque"):
        assert native[0][key] == python[0][key], key
    assert native[1] == python[1]


@pytest.mark.parametrize("alpha, stop_time, status", [(0.0, 0.03, COMPLETED), (1.0, 0.06, DIVERGED)])
def test_paper_loop_same_as_the_python_loop(fmu_dir, tmp_path, monkeypatch, alpha, stop_time, status):
    """Completed (case 1, alpha = 0) and ended by the plant's fmi2Discard (alpha = 1, at 0.042 s)."""
    scenario = make_scenario(1, "proposed", alpha, stop_time=stop_time, master="gauss-seidel")
    native, python = _both(scenario, fmu_dir, tmp_path, monkeypatch)
    assert native[0]["status"] == status
    _same(native, python)
    assert (tmp_path / "native" / METRICS_JSON).is_file()


def test_non_finite_output_same_as_the_python_loop(loop_fmus, tmp_path, monkeypatch):
    """The stand-in arm overflows without complaint: the C loop notices it after the step, as Python does."""
    fmus = find_fmus(stand_in_dir(loop_fmus, tmp_path / "fmus"))
    scenario = make_scenario(1, "proposed", stop_time=1.0, step=1e-3, master="gauss-seidel",
                             overrides=(("controller.Kp", "1e100"),))
    native, python = _both(scenario, fmus, tmp_path, monkeypatch)
    assert native[0]["status"] == DIVERGED and "became non-finite" in native[0]["message"]
    assert 0 < native[0]["t_end"] < 1.0
    _same(native, python)
