"""The sweep tables in docs/sweeps/, which the README's parameter studies quote, are what the
example specs and the current code give: each table has exactly the runs of its example spec, and
its shortest runs, made again now, give the same status and metrics."""
import math
from pathlib import Path

import pytest

from flexarm.orchestration.engines.runner import run_scenario
from flexarm.orchestration.studies import sweep
from flexarm.orchestration.studies.sweep.table import table_row
from flexarm.orchestration.studies.sweep.worker import fmu_manifest, manifest_digest

ROOT = Path(__file__).resolve().parents[3]
STUDIES = ("stability_map", "payload", "learning_rates")
#: Runs made again per table: the shortest ones of each engine (they diverge within a second).
RERUNS_PER_ENGINE = 2
#: Columns that describe how a run was made rather than what it computed.
NOT_COMPARED = ("wall_time_s", "fmus", "message", "warnings")
RTOL = 1e-6


def documented(name):
    spec = sweep.load_spec(ROOT / "docs" / "sweeps" / name / sweep.SPEC_COPY)
    _, rows = sweep.read_table(ROOT / "docs" / "sweeps" / name / sweep.RUNS_CSV)
    return spec, {row["run_id"]: row for row in rows}


@pytest.mark.parametrize("name", STUDIES)
def test_documented_table_has_the_runs_of_the_example_spec(name):
    spec, rows = documented(name)
    assert spec.source == (ROOT / "examples" / "sweeps" / f"{name}.toml").read_text()
    assert set(rows) == {run.run_id for run in sweep.expand(spec)}
    assert all(row["status"] in ("completed", "diverged") for row in rows.values())


def _close(recorded: str, computed: str) -> bool:
    try:
        a, b = float(recorded), float(computed)
    except ValueError:
        return recorded == computed
    return math.isclose(a, b, rel_tol=RTOL, abs_tol=1e-12)


@pytest.mark.parametrize("name", STUDIES)
def test_shortest_documented_runs_are_reproduced(name, fmu_dir, tmp_path):
    spec, rows = documented(name)
    runs = sweep.expand(spec)
    digest = manifest_digest(fmu_manifest(fmu_dir))
    chosen = []
    for engine in ("cosim", "monolithic"):
        of_engine = [run for run in runs if run.scenario.engine == engine]
        chosen += sorted(of_engine, key=lambda run: float(rows[run.run_id]["wall_time_s"]))[:RERUNS_PER_ENGINE]
    for run in chosen:
        recorded = rows[run.run_id]
        computed = table_row(run, run_scenario(run.scenario, tmp_path / run.run_id, fmus=fmu_dir), digest)
        assert computed["status"] == recorded["status"], run.run_id
        for column, value in recorded.items():
            if column not in NOT_COMPARED:
                assert _close(value, computed.get(column, "")), (run.run_id, column, value, computed.get(column))
