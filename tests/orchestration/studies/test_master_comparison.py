"""``flexarm masters``: the errors are taken where both runs wrote rows, and a short comparison
tells the implicit master from the explicit ones as the full one does."""
from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from flexarm.orchestration.engines.results_file import Results
from flexarm.orchestration.studies.master_comparison import MASTERS, max_error, rms_velocity

REPO = Path(__file__).resolve().parents[3]


def _results(time, y1, y2, theta_dot_2=None):
    columns = {"time": np.asarray(time, float), "plant.y[1]": np.asarray(y1, float),
               "plant.y[2]": np.asarray(y2, float)}
    if theta_dot_2 is not None:
        columns["plant.theta_dot[2]"] = np.asarray(theta_dot_2, float)
    return Results(columns)


def test_max_error_uses_the_common_rows_inside_the_window():
    reference = _results([0.0, 0.001, 0.002, 0.003], [0, 0, 0, 0], [0, 0, 0, 0])
    # the run stopped at 0.0025 s and wrote that row off the grid, with a huge value
    run = _results([0.0, 0.001, 0.002, 0.0025], [5.0, 0.1, -0.3, 99.0], [0, 0.2, 0, 99.0])
    assert max_error(run, reference, (0.001, 0.003)) == 0.3     # 0.0 left out by the window, 0.0025 by the grid
    assert max_error(run, reference, (0.0, 0.0)) == 5.0
    assert math.isnan(max_error(run, reference, (0.0025, 0.0029)))


def test_rms_velocity_over_the_window():
    run = _results([0.0, 0.5, 1.0], [0, 0, 0], [0, 0, 0], theta_dot_2=[100.0, 3.0, -4.0])
    assert rms_velocity(run, (0.5, 1.0)) == np.sqrt((9 + 16) / 2)


def test_short_comparison_writes_the_table(fmu_dir, tmp_path):
    fmus = Path(next(iter(fmu_dir.values()))).parent
    out = tmp_path / "masters"
    done = subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", "masters", "--out", str(out),
                           "--targets", "3", "4", "--scale", "0.03", "--fmus", str(fmus)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with open(out / "masters.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted((int(r["target"]), r["master"]) for r in rows) == sorted(
        (t, m) for t in (3, 4) for m in MASTERS)
    velocity = {r["master"]: float(r["value"]) for r in rows if r["target"] == "4"}
    # held sgn chatter: the explicit masters swing joint 2 at tens of rad/s, the implicit one does not
    assert velocity["implicit"] < 0.2 * min(velocity["jacobi"], velocity["gauss-seidel"])
    table = (out / "masters.md").read_text()
    assert table.startswith("| target | scenario |") and table.count("\n") == 4
    assert (out / "target_3" / "monolithic" / "results.csv").is_file()
