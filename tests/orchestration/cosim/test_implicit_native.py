"""The implicit master's steps in C (`cosim.implicit_native`) compute what its Python steps compute:
the same results file byte for byte and the same statistics on the paper's cases, the same ending
(discarded, failed) with the same message and rows, and the same steps after a state is set back."""
from __future__ import annotations

import numpy as np
import pytest
from test_implicit_master import run, stiff_spec  # the stiff stand-in loop

from flexarm.orchestration.cosim import implicit_native
from flexarm.orchestration.cosim.implicit_master import IMPLICIT
from flexarm.orchestration.cosim.stepwise import StepwiseSystem
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.errors import DIVERGED, FAILED

pytestmark = pytest.mark.skipif(implicit_native.library() is None, reason="no C compiler for the implicit step")


def _python_steps(monkeypatch) -> None:
    monkeypatch.setattr(implicit_native, "library", lambda: None)


@pytest.mark.parametrize("case, controller, alpha", [(1, "proposed", 0.0), (2, "proposed", 0.5), (2, "lewis", 1.0)])
def test_paper_cases_same_as_the_python_steps(fmu_dir, tmp_path, monkeypatch, case, controller, alpha):
    scenario = make_scenario(case, controller, alpha, stop_time=0.02, master=IMPLICIT)
    made = []
    for label in ("native", "python"):
        if label == "python":
            _python_steps(monkeypatch)
        metrics = run_scenario(scenario, tmp_path / label, fmus=fmu_dir)
        made.append((metrics, (tmp_path / label / RESULTS_CSV).read_bytes()))
    (native, native_rows), (python, python_rows) = made
    assert native["status"] == "completed" and native["macro_steps"] == 200
    for key in ("status", "t_end", "message", "macro_steps", "rms_tip_error", "peak_torque", "iteration"):
        assert native[key] == python[key], key
    assert native["iteration"]["evaluations"] > 0
    assert native_rows == python_rows


def _outcomes(spec_values, monkeypatch, loop_fmus, **options):
    made = []
    for label in ("native", "python"):
        if label == "python":
            _python_steps(monkeypatch)
        made.append(run(stiff_spec(loop_fmus, **spec_values), IMPLICIT, 1e-3, **options))
    return made


@pytest.mark.parametrize("values, status, words", [({"diverge_time": "0.0505"}, DIVERGED, "fmi2Discard"),
                                                   ({"fail_time": "0.02"}, FAILED, "simulated actuator fault")])
def test_a_failing_step_ends_the_run_as_the_python_steps_do(loop_fmus, monkeypatch, values, status, words):
    (native, native_sink), (python, python_sink) = _outcomes(values, monkeypatch, loop_fmus, stop_time=0.2,
                                                             output_interval=None)
    assert native.status == status and words in native.message
    assert (native.status, native.message, native.t_end, native.macro_steps, native.iteration) == \
        (python.status, python.message, python.t_end, python.macro_steps, python.iteration)
    assert native_sink.times == python_sink.times and native_sink.rows == python_sink.rows


def _stepped_with_a_restore(plan):
    """Rows at 0.01, 0.02 s; then set back to 0.01 s and stepped to 0.02 s again; and the master's state."""
    system = StepwiseSystem(plan, IMPLICIT, 1e-3)
    try:
        system.advance(0.01)
        saved = system.state()
        first = system.view.copy()
        system.advance(0.02)
        second = system.view.copy()
        system.restore(saved)
        system.advance(0.02)
        return first, second, system.view.copy(), system.state()
    finally:
        system.close()


def test_take_step_state_and_restore_as_the_python_steps(loop_fmus, monkeypatch):
    plan = plan_system(stiff_spec(loop_fmus))
    native = _stepped_with_a_restore(plan)
    _python_steps(monkeypatch)
    python = _stepped_with_a_restore(plan)
    assert np.array_equal(native[1], native[2])          # stepping on after the restore repeats the steps
    for a, b in zip(native[:3], python[:3]):
        assert np.array_equal(a, b)
    master_state = [k for k in native[3] if k.startswith("master.")]
    assert master_state == [k for k in python[3] if k.startswith("master.")] and "master.solver.dG" in master_state
    for key in master_state:
        assert np.array_equal(native[3][key], python[3][key], equal_nan=True), key
