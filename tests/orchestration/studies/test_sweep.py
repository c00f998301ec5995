"""Sweeps: spec parsing and expansion, runs on a local Dask cluster equal to runs made one by
one, resume, failed runs as rows, the command line and the plots."""
import csv
import io
import json
import shutil
from pathlib import Path

import pytest

from flexarm.orchestration import cli
from flexarm.orchestration.cli import exit_codes
from flexarm.orchestration.cosim.system import plan_system
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies import sweep
from flexarm.orchestration.studies.sweep.progress import SweepProgress
from flexarm.orchestration.studies.sweep.table import table_row
from flexarm.orchestration.studies.sweep.worker import RunTask, execute_run, fmu_manifest, manifest_digest

EXAMPLES = Path(__file__).resolve().parents[3] / "examples" / "sweeps"

STOP_TIME = 0.01
COMPARED_SPEC = f"""
description = "test sweep"
[base]
case = 2
stop_time = {STOP_TIME}
[[grid]]
controller = ["proposed", "lewis"]
"plant.m_p" = [0.0, 0.02]
"""
#: One more grid whose only run the plant rejects (m_p has minimum 0).
FAILING_GRID = """
[[grid]]
controller = ["proposed"]
"plant.m_p" = [-1.0]
"""


def spec_text(grid_lists: str) -> str:
    return f'[base]\ncase = 2\ncontroller = "proposed"\nstop_time = {STOP_TIME}\n[grid]\n{grid_lists}\n'


# -- spec -------------------------------------------------------------------------------------------

def test_grid_random_linked_and_zipped_axes():
    text = """
[base]
case = 2
controller = "proposed"
[grid]
alpha = [0.5, 1]
"controller.E & controller.Q" = [30, 90.0]
"plant.m_p & plant.J_p" = [[0.0, 0.0], [0.01, 0.0005]]
[random]
n = 3
seed = 7
"plant.damping" = { uniform = [0.2, 0.6] }
"controller.h" = { integers = [3, 5] }
"""
    runs = sweep.expand(sweep.parse_spec(text))
    assert len(runs) == 2 * 2 * 2 * 3
    assert len({r.run_id for r in runs}) == len(runs)
    for run in runs:
        values = dict(run.scenario.overrides)
        assert values["controller.E"] == values["controller.Q"]
        assert 0.2 <= float(values["plant.damping"]) <= 0.6
        assert values["controller.h"] in ("3", "4", "5")
        assert run.scenario.alpha in (0.5, 1.0)
    zipped = {(dict(r.scenario.overrides)["plant.m_p"], dict(r.scenario.overrides)["plant.J_p"]) for r in runs}
    assert zipped == {("0", "0"), ("0.01", "0.0005")}
    # every grid point sees the same samples
    samples = {}
    for run in runs:
        key = (run.scenario.alpha, run.point["controller.E"], run.point["plant.m_p"])
        samples.setdefault(key, []).append((run.point["plant.damping"], run.point["controller.h"]))
    assert len({tuple(s) for s in samples.values()}) == 1
    assert [r.run_id for r in sweep.expand(sweep.parse_spec(text))] == [r.run_id for r in runs]
    reseeded = sweep.expand(sweep.parse_spec(text.replace("seed = 7", "seed = 8")))
    assert {r.run_id for r in reseeded} != {r.run_id for r in runs}


def test_run_id_depends_on_values_not_on_their_spelling():
    def ids(grid):
        return [r.run_id for r in sweep.expand(sweep.parse_spec(spec_text(grid)))]

    assert ids('"plant.m_p" = [0, 0.01]') == ids('"plant.m_p" = [0.0, 1e-2]')
    assert ids("alpha = [1]") == ids("alpha = [1.0]")
    assert ids('"plant.m_p" = [0.01]') != ids('"plant.m_p" = [0.011]')
    # the stop time is part of a run's identity
    longer = sweep.parse_spec(spec_text('"plant.m_p" = [0.01]').replace(f"stop_time = {STOP_TIME}", "stop_time = 1"))
    assert [r.run_id for r in sweep.expand(longer)] != ids('"plant.m_p" = [0.01]')


@pytest.mark.parametrize("text, message", [
    ("colour = 1\n[base]\ncase = 2\ncontroller = 'proposed'", "unknown key"),
    ("[base]\ncase = 2\ncontroller = 'proposed'\nspeed = 3", "unknown key"),
    ("[base]\ncase = 2.5\ncontroller = 'proposed'", "not a int"),
    ("[base]\ncase = 2\ncontroller = 1", "not a str"),
    (spec_text('"plant.m_p & plant.J_p" = [[0.0, 0.0, 1.0]]'), "3 values for 2 names"),
    (spec_text('"m_p" = [0.0]'), "instance.variable"),
    (spec_text('alpha = []'), "non-empty list"),
    (spec_text('alpha = [0.5]\n[random]\nalpha = { uniform = [0, 1] }\nn = 2'), "swept twice"),
    (spec_text('alpha = [0.5]\n[random]\n"plant.m_p" = { uniform = [0, 1] }'), "needs n"),
    (spec_text('alpha = [0.5]\n[random]\nn = 2\n"plant.m_p" = { normal = [0, 1] }'), "must be one of"),
    (spec_text('alpha = [0.5]\n[random]\nn = 2\n"plant.m_p" = { log_uniform = [0, 1] }'), "low > 0"),
    ("[base]\ncase = 2\n[grid]\nalpha = [0.5]", "needs a case and a controller"),
    (spec_text("controller = ['pid']"), "unknown controller"),
    ("[base\n", "not valid TOML"),
])
def test_spec_errors(text, message):
    with pytest.raises(ConfigurationError, match=message):
        sweep.expand(sweep.parse_spec(text))


@pytest.mark.parametrize("name, runs", [("stability_map", 60), ("payload", 40), ("learning_rates", 60)])
def test_example_specs_name_variables_and_values_the_fmus_accept(name, runs, fmu_dir):
    spec = sweep.load_spec(EXAMPLES / f"{name}.toml")
    expanded = sweep.expand(spec)
    assert len(expanded) == runs
    for run in expanded:
        plan_system(run.scenario.system(fmu_dir))


def test_progress_counts_done_failed_and_remaining():
    out = io.StringIO()
    progress = SweepProgress(3, stream=out)
    progress.update(failed=False)
    progress.update(failed=True)
    assert "2/3 done, 1 failed, 1 remaining" in out.getvalue().split("\r")[-1]


def test_progress_into_a_log_writes_a_line_per_finished_run():
    out = io.StringIO()
    progress = SweepProgress(2, stream=out, terminal=False)
    progress.draw()
    progress.update(failed=False)
    progress.update(failed=True)
    progress.close()
    assert "\r" not in out.getvalue()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "1/2 done, 0 failed, 1 remaining" in lines[0] and "2/2 done, 1 failed" in lines[1]


# -- runs on a cluster ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def compared_sweep(client, fmu_dir, tmp_path_factory):
    """The compared spec plus a failing run, swept on 2 workers: (spec, out dir, report)."""
    spec = sweep.parse_spec(COMPARED_SPEC + FAILING_GRID)
    out_dir = tmp_path_factory.mktemp("sweep")
    report = sweep.run_sweep(spec, out_dir, fmus=fmu_dir, client=client)
    return spec, out_dir, report


def rows_by_id(out_dir):
    header, rows = sweep.read_table(out_dir / sweep.RUNS_CSV)
    return header, {row["run_id"]: row for row in rows}


def test_sweep_rows_equal_runs_made_one_by_one(compared_sweep, fmu_dir, tmp_path):
    """Every row of the 2-worker sweep equals the metrics.json of the same run made with `flexarm run`."""
    spec, out_dir, report = compared_sweep
    header, rows = rows_by_id(out_dir)
    runs = sweep.expand(sweep.parse_spec(COMPARED_SPEC))
    assert report.total == 5 and report.executed == 5 and report.skipped == 0
    assert set(rows) == {r.run_id for r in sweep.expand(spec)}
    digest = manifest_digest(fmu_manifest(fmu_dir))
    fmus_dir = next(iter(fmu_dir.values())).parent
    for run in runs:
        out = tmp_path / run.run_id
        argv = ["run", "--case", "2", "--controller", run.scenario.controller, "--stop-time", str(STOP_TIME),
                "--set", f"plant.m_p={run.point['plant.m_p']}", "--fmus", str(fmus_dir), "--quiet", "--out", str(out)]
        assert cli.main(argv) == exit_codes.EXIT_OK
        metrics = json.loads((out / "metrics.json").read_text())
        expected = table_row(run, metrics, digest)
        assert set(expected) <= set(header), "a metric of flexarm run has no column"
        assert expected["status"] in ("completed", "diverged")
        for column in header:
            if column != "wall_time_s":
                assert rows[run.run_id][column] == expected.get(column, ""), column
    assert {rows[r.run_id]["plant.m_p"] for r in runs} == {"0.0", "0.02"}


def test_a_rejected_value_is_a_row_with_its_error(compared_sweep):
    spec, out_dir, report = compared_sweep
    _, rows = rows_by_id(out_dir)
    errors = [row for row in rows.values() if row["status"] == sweep.ERROR]
    assert len(errors) == 1
    assert errors[0]["plant.m_p"] == "-1.0"
    assert "plant.m_p" in errors[0]["message"] and "below its minimum" in errors[0]["message"]
    assert errors[0]["t_end"] == "" and errors[0]["controller"] == "proposed"
    assert report.failed >= 1


def test_resume_skips_done_runs_and_reruns_lost_ones(client, fmu_dir, tmp_path):
    first = sweep.parse_spec(spec_text('"plant.m_p" = [0.0, 0.02]'))
    report = sweep.run_sweep(first, tmp_path, fmus=fmu_dir, client=client)
    assert report.executed == 2
    header, rows = sweep.read_table(tmp_path / sweep.RUNS_CSV)
    lost, kept = rows
    lost["status"] = sweep.LOST    # as if the worker running it had died
    with open(tmp_path / sweep.RUNS_CSV, "w", newline="") as f:
        writer = csv.DictWriter(f, header)
        writer.writeheader()
        writer.writerows([lost, kept])

    finer = sweep.parse_spec(spec_text('"plant.m_p" = [0.0, 0.01, 0.02]'))
    with pytest.raises(ConfigurationError, match="--resume"):
        sweep.run_sweep(finer, tmp_path, fmus=fmu_dir, client=client)
    report = sweep.run_sweep(finer, tmp_path, fmus=fmu_dir, client=client, resume=True)
    assert (report.total, report.skipped, report.executed) == (3, 1, 2)
    _, rows = sweep.read_table(tmp_path / sweep.RUNS_CSV)
    assert sorted(r["run_id"] for r in rows) == sorted(r.run_id for r in sweep.expand(finer))
    assert rows[0] == kept
    assert all(r["status"] != sweep.LOST for r in rows)
    assert (tmp_path / sweep.SPEC_COPY).read_text() == finer.source

    other = sweep.parse_spec(spec_text('"plant.damping" = [0.5]'))
    with pytest.raises(ConfigurationError, match="other columns"):
        sweep.run_sweep(other, tmp_path, fmus=fmu_dir, client=client, resume=True)


def test_keep_results_keeps_each_runs_files(client, fmu_dir, tmp_path):
    spec = sweep.parse_spec("keep_results = true\n" + spec_text("alpha = [1.0]"))
    sweep.run_sweep(spec, tmp_path, fmus=fmu_dir, client=client)
    (run,) = sweep.expand(spec)
    kept = tmp_path / sweep.RUNS_DIR / run.run_id
    assert (kept / "results.csv").is_file() and (kept / "metrics.json").is_file()


def test_a_worker_that_cannot_read_an_fmu_records_an_error(fmu_dir, tmp_path):
    copied = {model: shutil.copy(path, tmp_path / path.name) for model, path in fmu_dir.items()}
    manifest = fmu_manifest(copied)
    (tmp_path / "FlexibleArm.fmu").write_bytes(b"other bytes")
    run = sweep.expand(sweep.parse_spec(spec_text("alpha = [1.0]")))[0]
    outcome = execute_run(RunTask(run.run_id, run.scenario, manifest))
    assert outcome["status"] == sweep.ERROR and "differs from the client's" in outcome["message"]
    (tmp_path / "FlexibleArm.fmu").unlink()
    outcome = execute_run(RunTask(run.run_id, run.scenario, manifest))
    assert outcome["status"] == sweep.ERROR and "shared by the client and every worker" in outcome["message"]


# -- command line and plots ---------------------------------------------------------------------------

def flexarm_sweep(argv):
    return cli.main(["sweep", *argv])


def test_command_resumes_a_finished_sweep_and_plots_it(compared_sweep, fmu_dir, tmp_path, capsys):
    spec, out_dir, _ = compared_sweep
    header, rows = sweep.read_table(out_dir / sweep.RUNS_CSV)
    (tmp_path / "spec.toml").write_text(COMPARED_SPEC)
    sweep_dir = tmp_path / "sweep"
    sweep_dir.mkdir()
    with open(sweep_dir / sweep.RUNS_CSV, "w", newline="") as f:
        writer = csv.DictWriter(f, header)
        writer.writeheader()
        writer.writerows(r for r in rows if r["status"] != sweep.ERROR)
    fmus_dir = next(iter(fmu_dir.values())).parent
    assert flexarm_sweep([str(tmp_path / "spec.toml"), "--out", str(sweep_dir), "--resume",
                          "--fmus", str(fmus_dir)]) == 0
    written = capsys.readouterr().out
    figure = sweep_dir / "metrics_vs_plant_m_p.png"
    assert "4 runs: 4 already done, 0 run now" in written and str(figure) in written
    figure.unlink()

    assert flexarm_sweep(["--plot", str(sweep_dir)]) == 0
    written = capsys.readouterr().out
    assert str(figure) in written and figure.read_bytes().startswith(b"\x89PNG")
    summary = (sweep_dir / "summary.md").read_text()
    assert "test sweep" in summary and "4 runs" in summary
    assert all(row["run_id"] in summary for row in rows if row["status"] != sweep.ERROR)
    for argv in ([str(tmp_path / "spec.toml")], ["--plot", str(sweep_dir), str(tmp_path / "spec.toml")]):
        assert flexarm_sweep(argv) == exit_codes.EXIT_CONFIGURATION
        assert "flexarm: error:" in capsys.readouterr().err


def test_command_runs_on_an_existing_scheduler(client, fmu_dir, tmp_path, capsys):
    """--scheduler: the runs go to the workers of a cluster the command did not start."""
    (tmp_path / "spec.toml").write_text(spec_text('"plant.m_p" = [0.0, 0.02]'))
    fmus_dir = next(iter(fmu_dir.values())).parent
    argv = [str(tmp_path / "spec.toml"), "--out", str(tmp_path / "sweep"), "--fmus", str(fmus_dir),
            "--scheduler", client.scheduler.address, "--quiet"]
    assert flexarm_sweep(argv) == 0
    assert "2 runs: 0 already done, 2 run now (0 failed)" in capsys.readouterr().out
    _, rows = sweep.read_table(tmp_path / "sweep" / sweep.RUNS_CSV)
    assert sorted(row["status"] for row in rows) == ["completed", "completed"]
    argv[argv.index("--out") + 1] = str(tmp_path / "other")
    assert flexarm_sweep(argv + ["--workers", "2"]) == exit_codes.EXIT_CONFIGURATION
    assert "--workers sizes a local cluster" in capsys.readouterr().err


def test_stability_map_of_a_two_axis_grid(compared_sweep, tmp_path):
    """A map needs two numeric axes varying per group: the table of a controller x alpha x m_p
    grid made from the compared sweep's rows with alpha written in."""
    _, out_dir, _ = compared_sweep
    header, rows = sweep.read_table(out_dir / sweep.RUNS_CSV)
    kept = [dict(r, alpha=alpha) for r in rows if r["status"] != sweep.ERROR for alpha in ("0.5", "1.0")]
    (tmp_path / sweep.SPEC_COPY).write_text(
        COMPARED_SPEC.replace("[[grid]]", "[[grid]]\nalpha = [0.5, 1.0]"))
    with open(tmp_path / sweep.RUNS_CSV, "w", newline="") as f:
        writer = csv.DictWriter(f, header)
        writer.writeheader()
        writer.writerows(kept)
    from flexarm.orchestration.studies.sweep.plot import MAP_PNG, plot_sweep
    written = plot_sweep(tmp_path)
    assert tmp_path / MAP_PNG in written and (tmp_path / MAP_PNG).read_bytes().startswith(b"\x89PNG")
    assert {p.name for p in written} >= {"metrics_vs_alpha.png", "metrics_vs_plant_m_p.png", "summary.md"}


@pytest.mark.dask
def test_sweep_throughput_is_a_rate(fmu_dir):
    rate = sweep.sweep_throughput(1, runs=1, stop_time=0.002, fmus=fmu_dir)
    assert 0 < rate < float("inf")


def test_plots_against_one_axis_draw_a_curve_per_value_of_the_others():
    from flexarm.orchestration.studies.sweep.plot import MAX_SERIES, PlotAxis, _series
    payload = PlotAxis("plant.m_p", "plant.m_p", True, "plant.m_p")
    alpha = PlotAxis("alpha", "alpha", True, "alpha")
    rows = [{"alpha": str(a), "plant.m_p": str(m), "status": "completed"} for a in (0.5, 1.0) for m in (0.0, 0.05)]
    controller = PlotAxis("controller", "controller", False, "controller")
    rows = [dict(row, controller="proposed") for row in rows]
    curves = _series(payload, {"controller=proposed": rows}, [payload, alpha], [controller])
    assert [(label, len(members), joined) for label, members, joined in curves] == [
        ("proposed, alpha=0.5", 2, True), ("proposed, alpha=1.0", 2, True)]
    many = [{"alpha": str(a), "plant.m_p": "0.0", "status": "completed"} for a in range(MAX_SERIES + 1)]
    assert _series(payload, {"all runs": many}, [payload, alpha], []) == [("all runs", many, False)]
    other_grid = [{"alpha": "0.5", "status": "completed"}]          # a group whose grid does not set m_p
    assert _series(payload, {"controller=lewis": other_grid}, [payload, alpha], [controller]) == []
