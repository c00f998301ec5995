"""The master on FMI 3.0 FMUs and on systems of FMI 2.0 and FMI 3.0 FMUs: the same results as on FMI 2.0 FMUs."""
import numpy as np
import pytest
from fmpy.util import read_csv

from flexarm.orchestration.cosim.fmi3_elements import ElementView
from flexarm.orchestration.cosim.fmu_description import read_description
from flexarm.orchestration.engines.runner import RESULTS_CSV, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario


def results(fmus, out_dir, controller, **settings):
    metrics = run_scenario(make_scenario(1, controller, None, **settings), out_dir, fmus=fmus)
    return metrics, read_csv(out_dir / RESULTS_CSV)


def test_fmi3_description_is_split_into_the_fmi2_scalars(fmu_dir, fmu3_dir):
    fmi2 = read_description("plant", fmu_dir["FlexibleArm"])
    fmi3 = read_description("plant", fmu3_dir["FlexibleArm"])
    assert isinstance(fmi3, ElementView)
    described = lambda md: [(v.name, v.type, v.causality, v.unit, v.start) for v in md.modelVariables]   # noqa: E731
    assert described(fmi3) == described(fmi2)
    dependencies = lambda md: {u.variable.name: sorted(d.name for d in u.dependencies or []) for u in md.outputs}  # noqa: E731
    controller2 = read_description("c", fmu_dir["NNTipController"])
    controller3 = read_description("c", fmu3_dir["NNTipController"])
    assert dependencies(controller3) == dependencies(controller2) != {}


@pytest.mark.parametrize("controller", ["proposed", "lewis"])
def test_fmi2_fmi3_and_mixed_systems_give_the_same_csv(fmu_dir, fmu3_dir, tmp_path, controller):
    mixed = {**fmu_dir, "NNTipController": fmu3_dir["NNTipController"],
             "LewisNNController": fmu3_dir["LewisNNController"]}
    back = {**fmu3_dir, "NNTipController": fmu_dir["NNTipController"],
            "LewisNNController": fmu_dir["LewisNNController"]}
    runs = {name: results(fmus, tmp_path / name, controller, stop_time=0.2)
            for name, fmus in (("fmi2", fmu_dir), ("fmi3", fmu3_dir), ("mixed", mixed), ("back", back))}
    reference_metrics, reference = runs.pop("fmi2")
    for name, (metrics, rows) in runs.items():
        assert rows.dtype.names == reference.dtype.names, name
        assert len(rows) == len(reference) > 10, name
        assert metrics["status"] == reference_metrics["status"], name
        for column in reference.dtype.names:
            np.testing.assert_allclose(rows[column], reference[column], rtol=0, atol=1e-12, err_msg=f"{name} {column}")


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi", "implicit"])
def test_an_fmi3_run_ends_at_the_time_the_plant_returns_early(fmu_dir, fmu3_dir, tmp_path, master):
    """The paper's case 1 with the proposed controller diverges within 0.1 s: the FMI 2.0 plant discards
    the step, the FMI 3.0 plant returns early inside it, and the run ends at that time; the rows stop at
    the last communication point before it in both."""
    step = 1e-4
    fmi2, rows2 = results(fmu_dir, tmp_path / "fmi2", "proposed", stop_time=0.1, master=master)
    fmi3, rows3 = results(fmu3_dir, tmp_path / "fmi3", "proposed", stop_time=0.1, master=master)
    assert fmi2["status"] == fmi3["status"] == "diverged"
    assert "fmi2Discard from fmi2DoStep" in fmi2["message"]
    assert fmi2["t_end"] < fmi3["t_end"] < fmi2["t_end"] + step < 0.1
    assert f"plant: fmi3DoStep returned early at t = {fmi3['t_end']:.9g} s and asked to end the simulation" \
        in fmi3["message"]
    assert rows3["time"][-1] == rows2["time"][-1] == fmi2["t_end"]
    np.testing.assert_allclose(rows3["plant.y[1]"], rows2["plant.y[1]"], rtol=0, atol=1e-12)


def test_step_control_treats_an_early_return_like_a_discard(fmu_dir, fmu3_dir, tmp_path):
    """With step control the master halves the step where the plant returns early, as where it
    discards, down to the smallest step: both versions end diverged at the same communication point,
    within that smallest step of the time the FMI 3.0 plant returned at."""
    settings = dict(stop_time=0.1, master="gauss-seidel", step_tolerance=1e-3)
    fmi2, _ = results(fmu_dir, tmp_path / "fmi2", "proposed", **settings)
    fmi3, _ = results(fmu3_dir, tmp_path / "fmi3", "proposed", **settings)
    assert fmi2["status"] == fmi3["status"] == "diverged"
    assert "refused at the smallest step" in fmi3["message"]
    returned_at = float(fmi3["message"].split("returned early at t = ")[1].split(" s")[0])
    assert fmi3["t_end"] == fmi2["t_end"] <= returned_at < fmi2["t_end"] + 1e-4 / 2 ** 10
