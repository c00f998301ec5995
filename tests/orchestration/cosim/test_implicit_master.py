"""The implicit master on the stand-in loop: stable where the explicit masters blow up, first order
in the step, ends of a run, and the refusal of FMUs that cannot set their state back."""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_orchestrator import ListSink, loop_spec  # the stand-in loop of the explicit masters' tests

from flexarm.orchestration.cosim import implicit_native, master, masters
from flexarm.orchestration.cosim.implicit_master import IMPLICIT
from flexarm.orchestration.cosim.progress import NoProgress
from flexarm.orchestration.cosim.step_control import StepControl
from flexarm.orchestration.cosim.system import VariableRef, plan_system
from flexarm.orchestration.engines.scenarios import CONTROLLER, PLANT, TRAJECTORY, loop_connections
from flexarm.orchestration.errors import COMPLETED, DIVERGED, FAILED, INTERRUPTED, ConfigurationError

#: The stand-in PID with this derivative gain against FakeArm's inertia 0.1 kg m^2 makes the loop
#: stiff: eigenvalue about -(Kd + damping) / J = -4000 1/s, so holding the torque over a step is
#: unstable beyond 2 / 4000 = 5e-4 s.
STIFF_KD = "400"


def run(spec, master_name, step, stop_time=1.0, output_interval=0.008, stop=None):
    sink = ListSink()
    outcome = masters.simulate(plan_system(spec), master_name=master_name, stop_time=stop_time, step=step,
                               output_interval=output_interval, sink=sink, progress=NoProgress(),
                               stop=stop or master.StopRequest())
    return outcome, sink


def stiff_spec(fakes, **values):
    spec = loop_spec(fakes)
    spec.values[VariableRef(CONTROLLER, "Kd")] = STIFF_KD
    spec.values.update({VariableRef(PLANT, name): value for name, value in values.items()})
    return spec


def largest_difference(a: ListSink, b: ListSink) -> float:
    n = min(len(a.times), len(b.times))
    assert a.times[:n] == b.times[:n]
    return max(np.max(np.abs(a.column(f"plant.y[{i}]")[:n] - b.column(f"plant.y[{i}]")[:n])) for i in (1, 2))


@pytest.fixture(scope="module")
def stiff_reference(loop_fmus):
    outcome, sink = run(stiff_spec(loop_fmus), IMPLICIT, 1.25e-4)
    assert outcome.status == COMPLETED
    return sink


def test_stable_where_the_explicit_masters_blow_up_and_first_order_in_the_step(loop_fmus, stiff_reference):
    errors = []
    for step in (8e-3, 4e-3, 2e-3, 1e-3):
        outcome, sink = run(stiff_spec(loop_fmus), IMPLICIT, step)
        assert outcome.status == COMPLETED
        errors.append(largest_difference(sink, stiff_reference))
        explicit, explicit_sink = run(stiff_spec(loop_fmus), "gauss-seidel", step)
        assert explicit.status == DIVERGED or largest_difference(explicit_sink, stiff_reference) > 1e3
    # measured: 3.9e-3, 1.9e-3, 9.4e-4, 4.4e-4 rad: halving the step halves the error
    assert errors[0] < 0.01
    for coarse, fine in zip(errors, errors[1:]):
        assert 1.6 < coarse / fine < 2.6


def test_the_statistics_count_the_work_of_each_step(loop_fmus):
    outcome, _ = run(stiff_spec(loop_fmus), IMPLICIT, 1e-3, stop_time=0.2)
    stats = outcome.iteration
    assert stats["iterated"] == ["controller.tau[1]", "controller.tau[2]"]
    assert stats["holders"] == [PLANT] and stats["followers"] == [CONTROLLER]
    steps = outcome.macro_steps
    assert steps == 200 and stats["unconverged_steps"] == 0
    # every step sweeps at least once; the first step computes the sensitivities (two components)
    assert stats["sweeps"] >= steps and stats["sensitivity_sweeps"] >= 2 and stats["sensitivity_refreshes"] >= 1
    assert stats["holder_steps_per_step"] == pytest.approx((stats["sweeps"] + stats["sensitivity_sweeps"]) / steps)
    assert 1.0 <= stats["follower_steps_per_step"] <= stats["holder_steps_per_step"]


def test_a_discarded_step_ends_the_run_as_diverged_at_the_last_consistent_point(loop_fmus):
    outcome, sink = run(stiff_spec(loop_fmus, diverge_time="0.0505"), IMPLICIT, 1e-3, stop_time=0.2,
                        output_interval=None)
    assert outcome.status == DIVERGED and outcome.t_end == pytest.approx(0.051)
    assert "fmi2Discard" in outcome.message and "state out of range" in outcome.message
    assert sink.times[-1] == pytest.approx(0.051)


def test_an_fmu_error_fails_the_run(loop_fmus):
    outcome, _ = run(stiff_spec(loop_fmus, fail_time="0.02"), IMPLICIT, 1e-3, stop_time=0.2)
    assert outcome.status == FAILED and "simulated actuator fault" in outcome.message


@pytest.mark.parametrize("steps_in_c", [False, True])
def test_a_stop_request_ends_the_run_after_the_step(loop_fmus, monkeypatch, steps_in_c):
    """The Python steps stop after the step; the C steps (`implicit_native`) at the next output row."""
    if steps_in_c and implicit_native.library() is None:
        pytest.skip("no C compiler for the implicit master's step")
    if not steps_in_c:
        monkeypatch.setattr(implicit_native, "library", lambda: None)
    stop = master.StopRequest()
    stop.requested = True
    outcome, sink = run(stiff_spec(loop_fmus), IMPLICIT, 1e-3, stop=stop)
    assert outcome.status == INTERRUPTED and len(sink.times) == 2
    assert outcome.t_end == pytest.approx(8e-3 if steps_in_c else 1e-3)       # the output interval is 8 steps


def without_state(fmu: Path, out_dir: Path) -> Path:
    """A copy of `fmu` whose modelDescription.xml says canGetAndSetFMUstate="false"."""
    copy = out_dir / fmu.name
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(copy, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode("utf-8")
                assert 'canGetAndSetFMUstate="true"' in text
                data = text.replace('canGetAndSetFMUstate="true"', 'canGetAndSetFMUstate="false"').encode("utf-8")
            target.writestr(item, data)
    return copy


def test_refuses_a_looped_fmu_that_cannot_set_its_state_back(loop_fmus, tmp_path):
    fakes = dict(loop_fmus, FakeArm=without_state(loop_fmus["FakeArm"], tmp_path))
    with pytest.raises(ConfigurationError) as info:
        run(loop_spec(fakes), IMPLICIT, 1e-3, stop_time=0.1)
    message = str(info.value)
    assert "plant (FakeArm)" in message and "canGetAndSetFMUstate" in message and "--master gauss-seidel" in message
    outcome, _ = run(loop_spec(fakes), "gauss-seidel", 1e-3, stop_time=0.1)     # the explicit masters need no state
    assert outcome.status == COMPLETED


def test_an_fmu_outside_the_loop_need_not_set_its_state_back(loop_fmus, tmp_path):
    fakes = dict(loop_fmus, FakeTrajectory=without_state(loop_fmus["FakeTrajectory"], tmp_path))
    outcome, _ = run(loop_spec(fakes), IMPLICIT, 1e-3, stop_time=0.1)
    assert outcome.status == COMPLETED
    assert TRAJECTORY not in outcome.iteration["holders"] + outcome.iteration["followers"]


def test_step_control_is_refused_with_the_implicit_master(loop_fmus):
    with pytest.raises(ConfigurationError, match="step control"):
        masters.simulate(plan_system(loop_spec(loop_fmus)), master_name=IMPLICIT, stop_time=0.1, step=1e-3,
                         output_interval=None, sink=ListSink(), progress=NoProgress(), stop=master.StopRequest(),
                         step_control=StepControl())


def test_unknown_master_names_the_choices(loop_fmus):
    with pytest.raises(ConfigurationError, match="jacobi, gauss-seidel, implicit"):
        run(loop_spec(loop_fmus), "newton", 1e-3, stop_time=0.1)


def test_without_a_loop_it_steps_as_the_gauss_seidel_master(loop_fmus):
    """The plant's torque held at a given value: nothing is torn, nothing iterated, the same rows."""
    spec = loop_spec(loop_fmus, connections=[c for c in loop_connections() if c.target.instance != PLANT])
    spec.values.update({VariableRef(PLANT, "tau[1]"): "0.1", VariableRef(PLANT, "tau[2]"): "0"})
    (implicit, a), (_, b) = (run(spec, name, 1e-3, stop_time=0.1) for name in (IMPLICIT, "gauss-seidel"))
    assert implicit.iteration["iterated"] == [] and implicit.iteration["sensitivity_sweeps"] == 0
    assert a.rows == b.rows
