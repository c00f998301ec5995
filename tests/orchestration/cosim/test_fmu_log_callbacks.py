"""orchestration.fmu_log_callbacks: each FMU instance's log messages reach that instance's logger."""
import math

from fmpy_host import FmpyInstance, status_of

FMI_ERROR = 3


def _errors(fmu):
    return [text for status, _, text in fmu.messages if status == FMI_ERROR]


def test_messages_reach_the_instance_that_logged_them(demo_fmu, fmu_dir, tmp_path):
    """Two instances of different FMUs in one process; each logs after the other was instantiated."""
    demo = FmpyInstance(demo_fmu, tmp_path, "demo")
    trajectory = FmpyInstance(fmu_dir["TipTrajectory"], tmp_path, "trajectory")
    assert status_of(demo.slave.setReal, [demo.vr("u[1]")], [math.nan]) == FMI_ERROR
    assert any("u[1]" in text for text in _errors(demo)) and _errors(trajectory) == []
    parameter = next(v for v in trajectory.model_description.modelVariables
                     if v.causality == "parameter" and v.type == "Real")
    assert status_of(trajectory.slave.setReal, [parameter.valueReference], [math.inf]) == FMI_ERROR
    assert any(parameter.name in text for text in _errors(trajectory))
    assert not any(parameter.name in text for text in _errors(demo))
    demo.close()
    trajectory.close()


def test_routing_survives_a_closed_instance(demo_fmu, tmp_path):
    """An instance freed and collected leaves the routing of the others intact."""
    first, second = FmpyInstance(demo_fmu, tmp_path, "first"), FmpyInstance(demo_fmu, tmp_path, "second")
    second.close()
    del second
    assert status_of(first.slave.setReal, [first.vr("tau")], [-1.0]) == FMI_ERROR
    assert any("tau" in text for text in _errors(first))
    first.close()
