"""The loader's fast path: fmi2GetReal, fmi2SetReal and fmi2DoStep answered in C from the slave's buffer.

Through fmpy on the project's FMUs and the demo FMU: the fast path answers the calls of a
communication step of the plant, of both controllers, their direct-feedthrough torque included, and
of the trajectory, its outputs computed in C when read (the loader's counters say so), gives the same results bit for bit as the Python path
(FLEXARM_NO_FAST_PATH=1) on short co-simulations and across FMU state rollbacks, and leaves every
rule to Python: a value Python refuses, a bad step, a step Python discards, a parameter, a call out
of Step Mode go to Python, which logs and refuses them, and nothing changes. What the fast path
writes is what Python reads.
"""
import math

import numpy as np
import pytest
from fmpy_host import FmpyInstance, loader_counts, status_of

from flexarm.fmus.reference.trajectory import PAPER_T_SWITCH, Trajectory
from flexarm.orchestration.engines.runner import run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario

FMI_ERROR, FMI_DISCARD = 3, 2
H = 1e-3
CONTROLLERS = ("NNTipController", "LewisNNController")


def _served(fmu: FmpyInstance):
    """(fmi2GetReal, fmi2SetReal, fmi2DoStep) calls of the instance the loader answered itself."""
    return loader_counts(fmu, "flexarm_loader_served", 3)


def _outputs(fmu: FmpyInstance):
    return [v.valueReference for v in fmu.model_description.modelVariables
            if v.causality == "output" and v.type == "Real"]


def _inputs(fmu: FmpyInstance):
    return [v.valueReference for v in fmu.model_description.modelVariables if v.causality == "input"]


def _errors(fmu: FmpyInstance, mark: int):
    return [text for status, text in fmu.log_since(mark) if status == FMI_ERROR]


def test_the_calls_of_a_step_are_served_without_python(fmu_dir, tmp_path):
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm:
        arm.initialize()
        tau, outputs = [arm.vr("tau[1]"), arm.vr("tau[2]")], _outputs(arm)    # energy is computed in C
        for k in range(20):
            arm.slave.setReal(tau, [0.2, -0.1])
            arm.slave.doStep(k * H, H)
            arm.slave.getReal(outputs)
        assert _served(arm) == (20, 20, 20)


@pytest.mark.parametrize("model", CONTROLLERS)
def test_a_controller_step_and_its_torque_are_served_without_python(fmu_dir, tmp_path, model):
    with FmpyInstance(fmu_dir[model], tmp_path, "controller") as controller:
        controller.initialize()
        inputs, outputs = _inputs(controller), _outputs(controller)
        for k in range(5):
            controller.slave.setReal(inputs, [0.01 * (k + 1)] * len(inputs))
            controller.slave.getReal(outputs)      # tau and e: direct feedthrough, computed in C when read
            controller.slave.doStep(k * H, H)      # the weights' RK4 substeps in C
            controller.slave.getReal([controller.vr("W_norm")])
        assert _served(controller) == (10, 5, 5)


def _trajectory_run(fmu: FmpyInstance, first: int, steps: int, h: float):
    """The outputs after each of `steps` steps of size h from t = first h on."""
    outputs = _outputs(fmu)
    rows = []
    for k in range(first, first + steps):
        fmu.slave.doStep(k * h, h)
        rows.append(fmu.slave.getReal(outputs))
    return rows


def test_a_trajectory_step_and_its_outputs_are_served_without_python(fmu_dir, tmp_path):
    """The step only advances the time; the outputs are the trajectory at t + h, computed in C when read."""
    h = 0.3
    with FmpyInstance(fmu_dir["TipTrajectory"], tmp_path, "trajectory") as trajectory:
        trajectory.initialize()
        rows = np.array(_trajectory_run(trajectory, 0, 20, h))
        assert _served(trajectory) == (20, 0, 20)
    expected = np.array([np.concatenate(Trajectory().evaluate(k * h + h)) for k in range(20)])
    np.testing.assert_array_max_ulp(rows, expected, maxulp=1)
    assert 20 * h > PAPER_T_SWITCH and not rows[-1, 2:].any()      # held after t_switch


def test_a_restored_trajectory_state_repeats_its_steps_bit_for_bit_on_both_paths(fmu_dir, tmp_path, monkeypatch):
    h, runs = 0.07, []
    for fast in (True, False):
        if not fast:
            monkeypatch.setenv("FLEXARM_NO_FAST_PATH", "1")
        with FmpyInstance(fmu_dir["TipTrajectory"], tmp_path, f"trajectory_{fast}") as trajectory, \
                FmpyInstance(fmu_dir["TipTrajectory"], tmp_path, f"other_{fast}") as other:
            for fmu in (trajectory, other):
                fmu.slave.setupExperiment(startTime=0.0)
                fmu.slave.enterInitializationMode()
                fmu.slave.setInteger([fmu.vr("profile")], [3])            # quintic, over 2 s
                fmu.slave.setReal([fmu.vr("t_switch")], [2.0])
                fmu.slave.exitInitializationMode()
            _trajectory_run(trajectory, 0, 10, h)
            state = trajectory.slave.getFMUstate()
            ahead = _trajectory_run(trajectory, 10, 25, h)
            trajectory.slave.setFMUstate(state)
            again = _trajectory_run(trajectory, 10, 25, h)
            serialized = trajectory.slave.serializeFMUstate(state)
            trajectory.slave.freeFMUstate(state)
            copied = other.slave.deSerializeFMUstate(serialized)
            other.slave.setFMUstate(copied)
            other.slave.freeFMUstate(copied)
            elsewhere = _trajectory_run(other, 10, 25, h)
            assert again == ahead and elsewhere == ahead
            runs.append((ahead, _served(trajectory), _served(other)))
    (fast_rows, fast_served, other_served), (slow_rows, slow_served, _) = runs
    assert fast_rows == slow_rows and len({tuple(row) for row in fast_rows[:14]}) == 14    # moving until 2 s
    assert fast_served == (60, 0, 60) and other_served == (25, 0, 25) and slow_served == (0, 0, 0)


def test_without_the_fast_path_python_answers_every_call(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXARM_NO_FAST_PATH", "1")
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm:
        arm.initialize()
        arm.slave.setReal([arm.vr("tau[1]")], [0.2])
        arm.slave.doStep(0.0, H)
        assert arm.slave.getReal([arm.vr("theta_dot[1]")])[0] > 0.0
        assert _served(arm) == (0, 0, 0)


@pytest.mark.parametrize("case, controller, alpha, master, step, stop_time, status", [
    (1, "proposed", 0.0, "gauss-seidel", 1e-4, 0.02, "completed"),
    (2, "proposed", 0.0, "gauss-seidel", 1e-4, 0.02, "completed"),
    (1, "proposed", 0.0, "implicit", 1e-4, 0.01, "completed"),     # rolls the FMUs back with their states
    (1, "proposed", 1.0, "gauss-seidel", 1e-4, 0.05, "diverged"),  # the plant discards a step near t = 42 ms
    (1, "lewis", 0.0, "gauss-seidel", 2e-6, 0.003, "completed"),   # Gauss-Seidel needs steps below 4.2e-6 s
    (2, "lewis", 1.0, "implicit", 1e-4, 0.01, "completed"),
])
def test_fast_and_python_paths_give_the_same_run_bit_for_bit(fmu_dir, tmp_path, monkeypatch, case, controller, alpha,
                                                             master, step, stop_time, status):
    scenario = make_scenario(case, controller, alpha, master=master, step=step, stop_time=stop_time,
                             output_interval=1e-4)
    fast = run_scenario(scenario, tmp_path / "fast", fmus=fmu_dir)
    monkeypatch.setenv("FLEXARM_NO_FAST_PATH", "1")
    slow = run_scenario(scenario, tmp_path / "slow", fmus=fmu_dir)
    assert fast["status"] == slow["status"] == status
    rows = (tmp_path / "fast" / "results.csv").read_bytes()
    assert rows == (tmp_path / "slow" / "results.csv").read_bytes()
    assert rows.count(b"\n") > 20


def test_refused_inputs_go_to_python_and_change_nothing(fmu_dir, demo_fmu, tmp_path):
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm:
        arm.initialize()
        tau = [arm.vr("tau[1]"), arm.vr("tau[2]")]
        arm.slave.setReal(tau, [0.25, 0.5])
        for values, shown in (([math.nan, 0.0], "nan"), ([0.0, math.inf], "inf"), ([1.0, -math.inf], "-inf")):
            mark = len(arm.messages)
            assert status_of(arm.slave.setReal, tau, values) == FMI_ERROR
            name = "tau[1]" if math.isnan(values[0]) else "tau[2]"
            assert any(name in text and shown in text for text in _errors(arm, mark)), arm.log_since(mark)
            assert arm.slave.getReal(tau) == [0.25, 0.5]
        assert _served(arm)[1] == 1
    with FmpyInstance(demo_fmu, tmp_path, "demo") as demo:
        demo.initialize()
        u = [demo.vr("u[1]"), demo.vr("u[2]")]
        demo.slave.setReal(u, [1.0, 2.0])
        mark = len(demo.messages)
        assert status_of(demo.slave.setReal, u, [3.0, 100.5]) == FMI_ERROR
        assert any("u[2]" in text and "100.5" in text and "outside" in text for text in _errors(demo, mark))
        assert demo.slave.getReal(u) == [1.0, 2.0]


@pytest.mark.parametrize("model", CONTROLLERS)
def test_refused_controller_inputs_go_to_python_and_change_nothing(fmu_dir, tmp_path, model):
    with FmpyInstance(fmu_dir[model], tmp_path, "controller") as controller:
        controller.initialize()
        inputs = [controller.vr("y[1]"), controller.vr("y_dot[2]"), controller.vr("y_d[1]")]
        outputs = _outputs(controller)
        controller.slave.setReal(inputs, [0.1, -0.2, 0.3])
        before = controller.slave.getReal(outputs)
        for values, name, shown in (([math.nan, 0.0, 0.0], "y[1]", "nan"), ([0.0, math.inf, 0.0], "y_dot[2]", "inf"),
                                    ([0.0, 0.0, -math.inf], "y_d[1]", "-inf")):
            mark = len(controller.messages)
            assert status_of(controller.slave.setReal, inputs, values) == FMI_ERROR
            assert any(name in text and shown in text for text in _errors(controller, mark)), \
                controller.log_since(mark)
            assert controller.slave.getReal(inputs) == [0.1, -0.2, 0.3]
            assert controller.slave.getReal(outputs) == before     # the torque of the inputs kept
        assert before[:2] != [0.0, 0.0] and _served(controller)[:2] == (7, 1)


def test_diverging_weights_go_to_python_which_discards_the_step(fmu_dir, tmp_path):
    with FmpyInstance(fmu_dir["NNTipController"], tmp_path, "controller") as controller:
        controller.initialize()
        inputs, norms = _inputs(controller), [controller.vr("W_norm"), controller.vr("V_norm")]
        moderate = [0.1 * (i + 1) for i in range(len(inputs))]    # e = y_d - y = 0.4, 0.4
        controller.slave.setReal(inputs, moderate)
        controller.slave.doStep(0.0, H)
        before = controller.slave.getReal(norms)
        controller.slave.setReal(inputs, [1e200 * value for value in moderate])   # finite; the rate bound is not
        mark = len(controller.messages)
        assert status_of(controller.slave.doStep, H, H) == FMI_DISCARD
        assert any(status == FMI_DISCARD and "diverged" in text for status, text in controller.log_since(mark))
        assert controller.slave.getReal(norms) == before
        controller.slave.setReal(inputs, moderate)
        controller.slave.doStep(H, H)                              # still at t = H
        assert _served(controller)[2] == 2 and controller.slave.getReal(norms) != before


def _controller_run(fmu: FmpyInstance, first: int, steps: int):
    """Rows of all outputs (read after the inputs are set, then after the step) of `steps` steps from
    step `first` on, with inputs that change at every step."""
    inputs, outputs, rows = _inputs(fmu), _outputs(fmu), []
    for k in range(first, first + steps):
        fmu.slave.setReal(inputs, [0.02 * (k + 1) * (-1) ** i + 0.01 * i for i in range(len(inputs))])
        rows.append(fmu.slave.getReal(outputs))
        fmu.slave.doStep(k * H, H)
        rows.append(fmu.slave.getReal(outputs))
    return rows


@pytest.mark.parametrize("model", CONTROLLERS)
def test_a_restored_controller_state_repeats_its_steps_bit_for_bit_on_both_paths(fmu_dir, tmp_path, monkeypatch,
                                                                                 model):
    runs = []
    for fast in (True, False):
        if not fast:
            monkeypatch.setenv("FLEXARM_NO_FAST_PATH", "1")
        with FmpyInstance(fmu_dir[model], tmp_path, f"controller_{fast}") as controller, \
                FmpyInstance(fmu_dir[model], tmp_path, f"other_{fast}") as other:
            controller.initialize()
            other.initialize()
            _controller_run(controller, 0, 3)
            state = controller.slave.getFMUstate()
            ahead = _controller_run(controller, 3, 4)
            controller.slave.setFMUstate(state)                   # rolled back: the same law, its weights restored
            again = _controller_run(controller, 3, 4)
            serialized = controller.slave.serializeFMUstate(state)
            controller.slave.freeFMUstate(state)
            copied = other.slave.deSerializeFMUstate(serialized)
            other.slave.setFMUstate(copied)                       # into another instance: its law built anew
            other.slave.freeFMUstate(copied)
            elsewhere = _controller_run(other, 3, 4)
            assert again == ahead and elsewhere == ahead
            runs.append((ahead, _served(controller), _served(other)))
    (fast_rows, fast_served, other_served), (slow_rows, slow_served, _) = runs
    assert fast_rows == slow_rows and len({tuple(row) for row in fast_rows}) == len(fast_rows)
    assert fast_served == (22, 11, 11) and other_served == (8, 4, 4) and slow_served == (0, 0, 0)


@pytest.mark.parametrize("t, h, reason", [
    (0.0, 0.0, "step size"), (0.0, -H, "step size"), (0.0, math.nan, "step size"), (0.0, math.inf, "step size"),
    (0.5, H, "communication point"), (math.nan, H, "communication point"),
])
def test_bad_steps_go_to_python(fmu_dir, tmp_path, t, h, reason):
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm:
        arm.initialize()
        theta = [arm.vr("theta[1]"), arm.vr("theta_dot[1]")]
        arm.slave.setReal([arm.vr("tau[1]")], [0.5])
        before = arm.slave.getReal(theta)
        mark = len(arm.messages)
        assert status_of(arm.slave.doStep, t, h) == FMI_ERROR
        assert any(reason in text for text in _errors(arm, mark)), arm.log_since(mark)
        assert arm.slave.getReal(theta) == before
        arm.slave.doStep(0.0, H)                                # the slave is still at t = 0
        assert _served(arm)[2] == 1 and arm.slave.getReal(theta) != before


def test_parameters_and_other_states_stay_on_the_python_path(demo_fmu, tmp_path):
    demo = FmpyInstance(demo_fmu, tmp_path, "demo")
    demo.initialize()
    gain, tau = [demo.vr("gain")], [demo.vr("tau")]
    demo.slave.setReal(gain, [2.5])                             # tunable: set by Python ...
    assert demo.slave.getReal(gain) == [2.5]                    # ... and read from the buffer
    assert status_of(demo.slave.setReal, tau, [1.0]) == FMI_ERROR          # fixed after initialization
    assert _served(demo) == (1, 0, 0)
    demo.slave.terminate()
    mark = len(demo.messages)
    assert status_of(demo.slave.setReal, [demo.vr("u[1]")], [1.0]) == FMI_ERROR
    assert any("after fmi2Terminate" in text for text in _errors(demo, mark))
    assert _served(demo)[1] == 0
    demo.slave.freeInstance()


def test_values_set_on_the_fast_path_are_those_python_sees(demo_fmu, tmp_path):
    with FmpyInstance(demo_fmu, tmp_path, "demo") as demo:
        demo.initialize()
        u1, x1, y_ff1 = demo.vr("u[1]"), demo.vr("x[1]"), demo.vr("y_ff[1]")
        demo.slave.setReal([u1], [1.0])                         # served
        assert demo.slave.getReal([y_ff1]) == [0.1 * 1.0]       # Python's getter reads the value set
        demo.slave.doStep(0.0, 0.1)                             # Python steps with it
        assert demo.slave.getReal([x1])[0] == pytest.approx(1.0 - math.exp(-0.1 / 0.5), rel=1e-15)
        assert _served(demo)[:2] == (1, 1)


def test_a_reset_instance_is_served_again(fmu_dir, tmp_path):
    with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, "arm") as arm:
        outputs, tau = _outputs(arm), [arm.vr("tau[1]")]
        runs = []
        for _ in range(2):
            arm.initialize()
            arm.slave.setReal(tau, [0.5])
            arm.slave.doStep(0.0, H)
            runs.append(arm.slave.getReal(outputs))
            arm.slave.reset()
        assert runs[0] == runs[1] and _served(arm) == (2, 2, 2)


def _pushed_hard(fmu: FmpyInstance, steps: int):
    """Steps under a large torque until the plant discards one: the outputs and the statuses."""
    tau, outputs, rows = [fmu.vr("tau[1]"), fmu.vr("tau[2]")], _outputs(fmu), []
    for k in range(steps):
        fmu.slave.setReal(tau, [60.0, -40.0])
        status = status_of(fmu.slave.doStep, k * H, H)
        rows.append(fmu.slave.getReal(outputs) + [status])
        if status:
            break
    return np.array(rows)


def test_a_warning_and_a_discard_come_from_python_as_without_the_fast_path(fmu_dir, tmp_path, monkeypatch):
    runs = []
    for fast in (True, False):
        if not fast:
            monkeypatch.setenv("FLEXARM_NO_FAST_PATH", "1")
        with FmpyInstance(fmu_dir["FlexibleArm"], tmp_path, f"arm_{fast}") as arm:
            arm.slave.setupExperiment(startTime=0.0)
            arm.slave.enterInitializationMode()
            arm.slave.setReal([arm.vr("divergence_ratio")], [0.3])
            arm.slave.exitInitializationMode()
            rows = _pushed_hard(arm, 400)
            runs.append((rows, [(status, text) for status, _, text in arm.messages if status >= 1], _served(arm)))
    (fast_rows, fast_log, served), (slow_rows, slow_log, _) = runs
    assert fast_rows[-1, -1] == FMI_DISCARD and len(fast_rows) > 10
    np.testing.assert_array_equal(fast_rows, slow_rows)
    assert fast_log == slow_log
    assert sum("passed deflection_ratio_limit" in text for _, text in fast_log) == 1
    assert any(status == FMI_DISCARD and "diverged" in text for status, text in fast_log)
    assert 0 < served[2] < len(fast_rows)      # the warning's and the discarded step went to Python
