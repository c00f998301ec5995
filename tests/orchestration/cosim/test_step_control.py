"""orchestration.step_control: the checks made before a run under step control (no FMU built)."""
from types import SimpleNamespace

import pytest
from fmpy.model_description import CoSimulation, ModelDescription

from flexarm.orchestration.cosim.fmu_unit import can_roll_back
from flexarm.orchestration.cosim.step_control import StepControl
from flexarm.orchestration.errors import ConfigurationError


def _unit(name: str, with_state: bool) -> SimpleNamespace:
    """A unit of a system plan whose model description declares FMU states or not."""
    description = ModelDescription()
    description.modelName = f"{name}Model"
    description.coSimulation = CoSimulation()
    description.coSimulation.canGetAndSetFMUstate = with_state
    return SimpleNamespace(name=name, description=description)


def test_step_control_refuses_a_unit_without_fmu_states():
    plant, controller = _unit("plant", True), _unit("controller", False)
    assert can_roll_back(plant.description) and not can_roll_back(controller.description)
    StepControl().check(SimpleNamespace(units=[plant]))     # accepted: nothing raised
    with pytest.raises(ConfigurationError, match=r"which controller \(controllerModel\) does not provide"):
        StepControl().check(SimpleNamespace(units=[plant, controller]))
