"""Sweeps that survive faults, each made to happen: a worker killed in a run, the client killed or
interrupted, a row cut off in the middle of its write, a full disk, two commands on one folder, a
changed spec under --resume and an FMU file changed after the sweep started. Whatever happens,
runs.csv keeps whole rows, each run at most once, and --resume ends with the table of a sweep that
never failed. The runs use the stand-in FMUs (`packaging.stand_ins`), whose runs cost little."""
import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import dask
import pytest
from distributed.diagnostics.plugin import WorkerPlugin

from flexarm.orchestration import cli
from flexarm.orchestration.cli import exit_codes
from flexarm.orchestration.engines.runner import find_fmus
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.packaging.stand_ins import stand_in_dir
from flexarm.orchestration.studies import sweep
from flexarm.orchestration.studies.output_lock import LOCK_NAME
from flexarm.orchestration.studies.sweep import cluster, table
from flexarm.orchestration.studies.sweep.resume import runs_to_do
from flexarm.orchestration.studies.sweep.spec import run_id

DAMPING = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
SPEC = f"""[base]
case = 2
controller = "proposed"
stop_time = 0.02
[grid]
"plant.damping" = {list(DAMPING)}
"""
#: The first runs of SPEC: the sweep of the tests where a worker dies once (each death costs a worker start).
FEW_RUNS = DAMPING[:3]
FEW = SPEC.replace(str(list(DAMPING)), str(list(FEW_RUNS)))
#: How long a subprocess of these tests may take before it counts as hung.
TIMEOUT_S = 180


@pytest.fixture(scope="module")
def stand_ins(loop_fmus, tmp_path_factory) -> Path:
    """A --fmus directory of stand-in FMUs under the project's model names."""
    return stand_in_dir(loop_fmus, tmp_path_factory.mktemp("sweep_stand_ins"))


@pytest.fixture(scope="module")
def reference(client, stand_ins, tmp_path_factory):
    """The rows of SPEC swept without a fault, by run id."""
    out_dir = tmp_path_factory.mktemp("reference")
    sweep.run_sweep(sweep.parse_spec(SPEC), out_dir, fmus=find_fmus(stand_ins), client=client)
    return rows_by_id(out_dir)


def rows_by_id(out_dir: Path):
    _, rows = sweep.read_table(out_dir / sweep.RUNS_CSV)
    return {row["run_id"]: row for row in rows}


def whole_rows(out_dir: Path):
    """The rows of out_dir/runs.csv, checked to be whole and each run once."""
    contents = table.read_contents(out_dir / sweep.RUNS_CSV)
    assert contents.torn is None and not contents.misshapen
    ids = [row["run_id"] for row in contents.rows]
    assert len(ids) == len(set(ids)), "a run has two rows"
    return contents.rows


def assert_as_never_interrupted(out_dir: Path, reference, text: str = SPEC):
    """out_dir holds the runs of the spec `text` (SPEC or FEW) as swept without faults, with the same
    results (but the wall time)."""
    rows = {row["run_id"]: row for row in whole_rows(out_dir)}
    assert rows.keys() == {run.run_id for run in sweep.expand(sweep.parse_spec(text))}
    for key, row in rows.items():
        assert {k: v for k, v in row.items() if k != "wall_time_s"} == \
            {k: v for k, v in reference[key].items() if k != "wall_time_s"}
    assert {row["status"] for row in rows.values()} == {"completed"}


def write_spec(tmp_path: Path, text: str = SPEC, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def sweep_argv(spec_file: Path, out_dir: Path, stand_ins: Path, *more: str):
    return ["sweep", str(spec_file), "--out", str(out_dir), "--fmus", str(stand_ins), "--quiet", *more]


def fabricated_sweep(out_dir: Path, text: str = SPEC):
    """A sweep folder as a finished sweep of `text` leaves it, with made-up completed rows (no run made)."""
    spec = sweep.parse_spec(text)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / sweep.SPEC_COPY).write_text(text)
    runs = sweep.expand(spec)
    rows = table.RunTable(out_dir / sweep.RUNS_CSV, table.table_columns(spec))
    for run in runs:
        rows.append(table.table_row(run, {"status": "completed", "t_end": 0.02,
                                          "message": 'a message, with a comma,\n a line break and "quotes"'}, "f" * 12))
    rows.close()
    return spec, runs


# -- 1. a worker killed in a run ---------------------------------------------------------------------------

#: Seconds a worker has run before it is killed: a worker killed while its nanny still waits for its start
#: message is not restarted (the nanny gives up), which would leave the cluster without workers.
STARTED_S = 3.0


class KillWorkerInRun(WorkerPlugin):
    """Kills (SIGKILL) the worker process that starts the co-simulation of run `run_id`, inside its task:
    every time, or only the first time when `marker` names a file (created by that first kill)."""

    name = "kill-worker-in-run"

    def __init__(self, run_id: str, marker=None):
        self.run_id, self.marker = run_id, None if marker is None else str(marker)

    def _kills_now(self) -> bool:
        if self.marker is None:
            return True
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL))
            return True
        except FileExistsError:
            return False

    def setup(self, worker):
        from flexarm.orchestration.studies.sweep import worker as sweep_worker
        self._module, self._real = sweep_worker, sweep_worker.run_scenario
        started = time.monotonic()

        def run_scenario(scenario, out_dir, fmus):
            if run_id(scenario) == self.run_id and self._kills_now():
                time.sleep(max(0.0, STARTED_S - (time.monotonic() - started)))
                os.kill(os.getpid(), signal.SIGKILL)
            return self._real(scenario, out_dir, fmus=fmus)

        sweep_worker.run_scenario = run_scenario

    def teardown(self, worker):
        self._module.run_scenario = self._real


@pytest.fixture(scope="module")
def fragile_cluster():
    """A local cluster to kill workers of, standing for an existing scheduler. A task is given up after
    its second worker died running it, and a worker holds one task at a time (no task queued on it),
    so that a worker's death counts against the run it was running only."""
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        with sweep.dask_client(workers=2) as client:
            yield client


@contextmanager
def plugin_on(client, plugin):
    client.register_plugin(plugin)
    try:
        yield plugin
    finally:
        client.unregister_worker_plugin(plugin.name)


@pytest.mark.dask
def test_a_worker_killed_in_a_run_is_replaced_and_the_run_rerun_on_the_local_cluster(stand_ins, reference, tmp_path,
                                                                                     monkeypatch):
    spec = sweep.parse_spec(FEW)
    victim = sweep.expand(spec)[0].run_id
    marker = tmp_path / "killed"
    real_client = cluster.dask_client

    @contextmanager
    def killing_client(*args, **kwargs):      # the sweep's own local cluster, with the killer on its workers
        with real_client(*args, **kwargs) as client:
            client.register_plugin(KillWorkerInRun(victim, marker))
            yield client

    monkeypatch.setattr(cluster, "dask_client", killing_client)
    report = sweep.run_sweep(spec, tmp_path / "sweep", fmus=find_fmus(stand_ins), workers=2)
    assert marker.exists(), "no worker was killed"
    assert (report.total, report.executed, report.failed) == (len(FEW_RUNS), len(FEW_RUNS), 0)
    assert_as_never_interrupted(tmp_path / "sweep", reference, FEW)


@pytest.mark.dask
def test_a_worker_killed_in_a_run_on_an_existing_scheduler(fragile_cluster, stand_ins, reference, tmp_path, capsys):
    victim = sweep.expand(sweep.parse_spec(FEW))[-1].run_id
    marker = tmp_path / "killed"
    argv = sweep_argv(write_spec(tmp_path, FEW), tmp_path / "sweep", stand_ins, "--scheduler",
                      fragile_cluster.scheduler.address)
    with plugin_on(fragile_cluster, KillWorkerInRun(victim, marker)):
        assert cli.main(argv) == exit_codes.EXIT_OK
    assert marker.exists(), "no worker was killed"
    assert f"{len(FEW_RUNS)} runs: 0 already done, {len(FEW_RUNS)} run now (0 failed)" in capsys.readouterr().out
    assert_as_never_interrupted(tmp_path / "sweep", reference, FEW)


@pytest.mark.dask
def test_a_run_whose_every_worker_dies_is_lost_with_the_reason_and_resume_reruns_it(fragile_cluster, stand_ins,
                                                                                     reference, tmp_path, capsys):
    """All of SPEC, so that its runs are queued on the scheduler (a group larger than twice the threads)
    and a worker holds only the run it runs: a worker's death counts against the victim only."""
    victim = sweep.expand(sweep.parse_spec(SPEC))[2].run_id
    argv = sweep_argv(write_spec(tmp_path), tmp_path / "sweep", stand_ins, "--scheduler",
                      fragile_cluster.scheduler.address)
    with plugin_on(fragile_cluster, KillWorkerInRun(victim)):
        assert cli.main(argv) == exit_codes.EXIT_FAILED
    assert f"{len(DAMPING)} runs: 0 already done, {len(DAMPING)} run now (1 failed)" in capsys.readouterr().out
    rows = {row["run_id"]: row for row in whole_rows(tmp_path / "sweep")}
    assert rows.keys() == reference.keys()
    lost = rows.pop(victim)
    assert lost["status"] == sweep.LOST
    assert lost["message"].startswith("KilledWorker: ") and "workers died while running it" in lost["message"]
    assert {row["status"] for row in rows.values()} == {"completed"}

    assert cli.main([*argv, "--resume"]) == exit_codes.EXIT_OK
    assert f"{len(DAMPING)} runs: {len(DAMPING) - 1} already done, 1 run now (0 failed)" in capsys.readouterr().out
    assert_as_never_interrupted(tmp_path / "sweep", reference)


@pytest.mark.dask
def test_runs_left_without_workers_are_lost_rows_with_the_reason(stand_ins, tmp_path, monkeypatch):
    """The local cluster's last worker gone for good (as when its nanny cannot restart it): after the
    scheduler's no-workers timeout, shortened here, the runs not done are rows lost with Dask's reason,
    and the sweep ends."""
    monkeypatch.setattr(cluster, "NO_WORKERS_TIMEOUT", "2s")
    with sweep.dask_client(workers=1) as client:
        client.retire_workers(list(client.scheduler_info()["workers"]))
        assert client.scheduler_info()["workers"] == {}
        report = sweep.run_sweep(sweep.parse_spec(SPEC), tmp_path, fmus=find_fmus(stand_ins), client=client)
    rows = whole_rows(tmp_path)
    assert len(rows) == report.executed == report.failed == len(DAMPING)
    assert {row["status"] for row in rows} == {sweep.LOST}
    assert all(row["message"].startswith("NoWorkerError: Attempted to run task ") and
               "waiting without any running workers" in row["message"] for row in rows)


# -- 2. and 3. the client killed, interrupted, or killed in the middle of a row ---------------------------------

STOPPED_CLIENT = """
import os, signal, sys, time
from flexarm.orchestration.cli import main
from flexarm.orchestration.studies.sweep import table

rows_before, how = int(sys.argv[1]), sys.argv[2]
append, appended = table.RunTable.append, []

def append_then_stop(self, row):
    if how == "torn" and len(appended) == rows_before:      # killed in the middle of writing a row
        line = table.csv_line(self.columns, row).encode()
        with open(self.path, "ab") as f:
            f.write(line[: len(line) // 2])
        os.kill(os.getpid(), signal.SIGKILL)
    append(self, row)
    appended.append(row)
    if len(appended) == rows_before and how == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    if len(appended) == rows_before and how == "ctrl-c":    # as on a terminal: to the whole process group
        os.killpg(os.getpgrp(), signal.SIGINT)
        time.sleep(10)      # the signal arrives here (at once, or late on a loaded machine), not in Dask's code

table.RunTable.append = append_then_stop
sys.exit(main(sys.argv[3:]))
"""


@pytest.mark.dask
@pytest.mark.parametrize("how", ["kill", "ctrl-c", "torn"])
def test_a_client_stopped_mid_sweep_leaves_whole_rows_and_resume_finishes_the_sweep(how, client, stand_ins, reference,
                                                                                     tmp_path, capsys):
    """The client, running its own local cluster, killed (SIGKILL) or interrupted (SIGINT) after 2 rows, or
    killed while writing its third; then --resume on the cluster of `client`."""
    out_dir = tmp_path / "sweep"
    argv = sweep_argv(write_spec(tmp_path), out_dir, stand_ins)
    # Ctrl-C acting as on a terminal also where pytest runs with SIGINT ignored (a background job of a
    # non-interactive shell), which its children would inherit
    process = subprocess.Popen([sys.executable, "-c", STOPPED_CLIENT, "2", how, *argv, "--workers", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _, stderr = process.communicate(timeout=TIMEOUT_S)
    finally:
        try:
            os.killpg(process.pid, signal.SIGKILL)       # worker processes the client may have left
        except ProcessLookupError:
            pass
    if how == "ctrl-c":
        assert process.returncode == exit_codes.EXIT_INTERRUPTED, stderr
        table_path = out_dir / sweep.RUNS_CSV
        assert f"sweep interrupted; the finished runs are in {table_path}, continue with --resume" in stderr
        assert "Traceback" not in stderr, "a worker process was interrupted too"
    else:
        assert process.returncode == -signal.SIGKILL, stderr
    contents = table.read_contents(out_dir / sweep.RUNS_CSV)
    assert len(contents.rows) == 2 and not contents.misshapen
    assert (contents.torn is not None) == (how == "torn")

    assert cli.main([*argv, "--resume", "--scheduler", client.scheduler.address]) == exit_codes.EXIT_OK
    said = capsys.readouterr()
    assert f"{len(DAMPING)} runs: 2 already done, {len(DAMPING) - 2} run now (0 failed)" in said.out
    warnings = [line for line in said.err.splitlines() if "cut off" in line]
    if how == "torn":
        assert len(warnings) == 1
        assert warnings[0].startswith(f"flexarm: warning: {out_dir / sweep.RUNS_CSV}: its last row (run ")
        assert "the row is dropped and its run runs again" in warnings[0]
    else:
        assert warnings == []
    assert_as_never_interrupted(out_dir, reference)


def _cut(text: str, where: str) -> str:
    """`text` cut in its last row: in its last cell, inside its quoted message, right after the line
    break inside that message, or just before its line end."""
    start = text.rstrip("\r\n").rfind("\r\n") + 2
    last = text[start:]
    cut = {"in the last cell": len(last) - 6, "in the quoted message": last.index("a comma"),
           "after the line break in the message": last.index("\n") + 1, "before the line end": len(last) - 2}[where]
    return text[: start + cut]


@pytest.mark.parametrize("where", ["in the last cell", "in the quoted message", "after the line break in the message",
                                   "before the line end"])
def test_a_row_cut_off_is_told_in_one_line_and_dropped_so_that_its_run_runs_again(where, tmp_path, capsys):
    spec, runs = fabricated_sweep(tmp_path)
    path = tmp_path / sweep.RUNS_CSV
    whole = path.read_bytes().decode()
    path.write_bytes(_cut(whole, where).encode())
    contents = table.read_contents(path)
    assert contents.torn is not None and len(contents.rows) == len(runs) - 1       # what a reader sees
    assert sweep.read_table(path)[1] == contents.rows

    assert runs_to_do(spec, runs, tmp_path, resume=True) == [runs[-1]]
    said = capsys.readouterr().err.strip().splitlines()
    assert said == [f"flexarm: warning: {path}: its last row (run {runs[-1].run_id}) was cut off while it was "
                    f"written (the sweep was stopped then); the row is dropped and its run runs again"]
    assert path.read_bytes().decode() == whole[: whole.rstrip("\r\n").rfind("\r\n") + 2]
    assert runs_to_do(spec, runs, tmp_path, resume=True) == [runs[-1]]         # repaired: nothing more to say
    assert capsys.readouterr().err == ""


def test_a_header_cut_off_starts_the_table_again(tmp_path, capsys):
    spec, runs = fabricated_sweep(tmp_path)
    path = tmp_path / sweep.RUNS_CSV
    path.write_text(path.read_text()[:40])
    assert runs_to_do(spec, runs, tmp_path, resume=True) == runs
    assert "its header was cut off while it was written" in capsys.readouterr().err
    assert sweep.read_table(path) == (table.table_columns(spec), [])


# -- 4. no space left on the device while runs.csv is written --------------------------------------------------

def _refuse_runs_csv_writes_after(monkeypatch, whole_writes: int):
    """Writes to a runs.csv succeed `whole_writes` times, the next one is cut short (half written) and
    every later one fails with ENOSPC, as on a disk that fills up."""
    real_write, calls = os.write, []

    def write(fd, data):
        if not os.readlink(f"/proc/self/fd/{fd}").endswith(f"/{sweep.RUNS_CSV}"):
            return real_write(fd, data)
        calls.append(len(data))
        if len(calls) <= whole_writes:
            return real_write(fd, data)
        if len(calls) == whole_writes + 1:
            return real_write(fd, bytes(data)[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(table.os, "write", write)


def _assert_one_line_error_naming(capsys, path: Path):
    said = capsys.readouterr().err.strip().splitlines()
    assert len(said) == 1, said
    assert said[0].startswith(f"flexarm: error: writing {path} failed: No space left on device")
    return said[0]


@pytest.mark.dask
def test_a_full_disk_while_rows_are_written_ends_the_sweep_in_one_line_and_resume_continues(client, stand_ins,
                                                                                             reference, tmp_path,
                                                                                             monkeypatch, capsys):
    out_dir = tmp_path / "sweep"
    argv = sweep_argv(write_spec(tmp_path), out_dir, stand_ins, "--scheduler", client.scheduler.address)
    _refuse_runs_csv_writes_after(monkeypatch, whole_writes=3)        # the header and 2 rows
    assert cli.main(argv) == exit_codes.EXIT_FAILED
    line = _assert_one_line_error_naming(capsys, out_dir / sweep.RUNS_CSV)
    assert "the rows before are kept whole; continue with --resume once there is space" in line
    assert len(whole_rows(out_dir)) == 2
    monkeypatch.undo()
    assert cli.main([*argv, "--resume"]) == exit_codes.EXIT_OK
    assert_as_never_interrupted(out_dir, reference)


def _fill(folder: Path, pages_left: int) -> Path:
    """Fill the filesystem of `folder` up to `pages_left` free blocks; returns the file that fills it."""
    stat = os.statvfs(folder)
    filler = folder / f"filler{len(list(folder.glob('filler*')))}"
    filler.write_bytes(b"\0" * ((stat.f_bavail - pages_left) * stat.f_frsize))
    assert os.statvfs(folder).f_bavail == pages_left
    return filler


@pytest.mark.dask
def test_a_sweep_on_a_filesystem_that_fills_up(client, stand_ins, small_filesystem, tmp_path, capsys):
    """On a real small filesystem with room for the lock, the spec copy and one block of the table:
    the sweep stops at the row that does not fit, the rows before stay whole, --resume ends it; then
    the filesystem is filled again, and drawing the figures stops with an error naming the first."""
    runs = 24
    shorter = SPEC.replace("stop_time = 0.02", "stop_time = 0.005")
    spec_file = write_spec(tmp_path, shorter.replace(str(list(DAMPING)), str([0.05 * (i + 1) for i in range(runs)])))
    out_dir = small_filesystem / "sweep"
    argv = sweep_argv(spec_file, out_dir, stand_ins, "--scheduler", client.scheduler.address)
    filler = _fill(small_filesystem, pages_left=3)
    assert cli.main(argv) == exit_codes.EXIT_FAILED
    _assert_one_line_error_naming(capsys, out_dir / sweep.RUNS_CSV)
    assert 0 < len(whole_rows(out_dir)) < runs
    filler.unlink()        # (resumed without the command's figures, which would not fit on this filesystem)
    report = sweep.run_sweep(sweep.load_spec(spec_file), out_dir, fmus=find_fmus(stand_ins), client=client,
                             resume=True)
    assert report.skipped + report.executed == runs and report.failed == 0
    rows = whole_rows(out_dir)
    assert len(rows) == runs and {row["status"] for row in rows} == {"completed"}

    _fill(small_filesystem, pages_left=0)                 # and the figures do not fit
    assert cli.main(["sweep", "--plot", str(out_dir)]) == exit_codes.EXIT_FAILED
    _assert_one_line_error_naming(capsys, out_dir / "metrics_vs_plant_damping.png")
    assert not (out_dir / "metrics_vs_plant_damping.png").exists()
    assert whole_rows(out_dir) == rows


def test_a_sweep_on_a_full_filesystem_stops_at_its_lock_file(stand_ins, small_filesystem, tmp_path, capsys):
    out_dir = small_filesystem / "sweep"
    out_dir.mkdir()
    _fill(small_filesystem, pages_left=0)
    assert cli.main(sweep_argv(write_spec(tmp_path), out_dir, stand_ins)) == exit_codes.EXIT_FAILED
    _assert_one_line_error_naming(capsys, out_dir / LOCK_NAME)
    assert sorted(p.name for p in out_dir.iterdir()) == [LOCK_NAME]


# -- 5. two commands writing into one folder -----------------------------------------------------------------

@pytest.mark.dask
def test_commands_started_on_the_folder_of_a_running_sweep_are_refused(client, stand_ins, reference, tmp_path,
                                                                       monkeypatch):
    """While a sweep runs (after its first row), the same sweep resumed, another sweep and a reproduce are
    started on its folder: each is refused in one line naming the sweep; the sweep's folder is its own."""
    out_dir = tmp_path / "sweep"
    spec_file = write_spec(tmp_path)
    other = write_spec(tmp_path, SPEC.replace('"plant.damping"', '"plant.J"'), "other.toml")
    commands = [sweep_argv(spec_file, out_dir, stand_ins, "--resume"), sweep_argv(other, out_dir, stand_ins),
                ["reproduce", "--out", str(out_dir), "--fmus", str(stand_ins), "--quiet"]]
    answers = []
    append = table.RunTable.append

    def append_and_start_the_others(self, row):
        append(self, row)
        while commands:
            answers.append(subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", *commands.pop()],
                                          capture_output=True, text=True, timeout=TIMEOUT_S))

    monkeypatch.setattr(table.RunTable, "append", append_and_start_the_others)
    report = sweep.run_sweep(sweep.parse_spec(SPEC), out_dir, fmus=find_fmus(stand_ins), client=client)
    assert len(answers) == 3
    for done in answers:
        assert done.returncode == exit_codes.EXIT_CONFIGURATION, done.stderr
        (said,) = done.stderr.strip().splitlines()
        assert said.startswith(f"flexarm: error: {out_dir} is in use by flexarm sweep (process {os.getpid()} on ")
        assert said.endswith("); wait for it to end or choose another --out")
    assert report.executed == len(DAMPING)
    assert_as_never_interrupted(out_dir, reference)
    assert (out_dir / sweep.SPEC_COPY).read_text() == SPEC
    assert sorted(p.name for p in out_dir.iterdir()) == sorted([LOCK_NAME, sweep.RUNS_CSV, sweep.SPEC_COPY])


# -- 6. a changed spec under --resume ------------------------------------------------------------------------

@pytest.mark.parametrize("change, says, foreign", [
    (("stop_time = 0.02", "stop_time = 0.04"), "[base] stop_time 0.02 -> 0.04", len(DAMPING)),
    (('controller = "proposed"', 'controller = "lewis"'), "[base] controller proposed -> lewis", len(DAMPING)),
    (("[grid]", '[base.set]\n"plant.J" = 0.2\n[grid]'), "[base.set] plant.J unset -> 0.2", len(DAMPING)),
    ((", 0.6]", ", 0.7]"), "plant.damping = 0.6 no longer in a grid", 1),
    (("[grid]", "[grid]\nalpha = [0.5]"), "newly swept: alpha", len(DAMPING)),
])
def test_resume_with_a_changed_spec_is_refused_with_what_differs(change, says, foreign, tmp_path):
    fabricated_sweep(tmp_path)
    before = (tmp_path / sweep.RUNS_CSV).read_bytes()
    changed = sweep.parse_spec(SPEC.replace(*change))
    with pytest.raises(ConfigurationError, match="are not runs of this spec") as refused:
        sweep.run_sweep(changed, tmp_path, fmus={}, resume=True)
    assert says in str(refused.value) and "resuming would mix two studies" in str(refused.value)
    assert f"{foreign} of the {len(DAMPING)} rows of {tmp_path / sweep.RUNS_CSV}" in str(refused.value)
    assert (tmp_path / sweep.RUNS_CSV).read_bytes() == before
    assert (tmp_path / sweep.SPEC_COPY).read_text() == SPEC


def test_resume_with_other_axes_is_refused_through_the_command_line(stand_ins, tmp_path, capsys):
    fabricated_sweep(tmp_path / "sweep")
    spec_file = write_spec(tmp_path, SPEC.replace('"plant.damping"', '"plant.J"'))
    assert cli.main(sweep_argv(spec_file, tmp_path / "sweep", stand_ins, "--resume")) == \
        exit_codes.EXIT_CONFIGURATION
    said = capsys.readouterr().err.strip().splitlines()
    assert len(said) == 1 and "has other columns than this sweep" in said[0]
    assert "no longer swept: plant.damping; newly swept: plant.J" in said[0]


def test_resume_with_other_random_draws_is_refused(tmp_path):
    text = SPEC + '[random]\nn = 3\nseed = 1\n"plant.J" = { uniform = [0.05, 0.2] }\n'
    fabricated_sweep(tmp_path, text)
    for change, says in ((("seed = 1", "seed = 2"), "[random] seed 1 -> 2"), (("n = 3", "n = 2"), "[random] n 3 -> 2"),
                         (("0.05, 0.2", "0.05, 0.3"), "[random] plant.J uniform [0.05, 0.2] -> uniform [0.05, 0.3]")):
        with pytest.raises(ConfigurationError, match="are not runs of this spec") as refused:
            sweep.run_sweep(sweep.parse_spec(text.replace(*change)), tmp_path, fmus={}, resume=True)
        assert says in str(refused.value)


def test_resume_with_more_values_and_samples_runs_only_the_new_runs(tmp_path):
    text = SPEC + '[random]\nn = 2\nseed = 1\n"plant.J" = { uniform = [0.05, 0.2] }\n'
    _, runs = fabricated_sweep(tmp_path, text)
    more = sweep.parse_spec(text.replace("n = 2", "n = 3").replace(", 0.6]", ", 0.6, 0.7]"))
    todo = runs_to_do(more, sweep.expand(more), tmp_path, resume=True)
    assert len(todo) == len(sweep.expand(more)) - len(runs) == (len(DAMPING) + 1) * 3 - len(DAMPING) * 2
    assert not {run.run_id for run in todo} & {run.run_id for run in runs}


# -- 7. an FMU file changed after the sweep started -----------------------------------------------------------

@pytest.mark.dask
def test_an_fmu_changed_after_the_sweep_started_makes_error_rows_naming_it(client, loop_fmus, reference, tmp_path,
                                                                           monkeypatch, capsys):
    """The plant's FMU is replaced (by another stand-in) after the client took the digests of the FMU
    files and before any worker ran a task: every run is an error row naming the file; --resume with
    the file restored runs them."""
    fmus_dir = stand_in_dir(loop_fmus, tmp_path / "fmus")
    plant = fmus_dir / "FlexibleArm.fmu"
    real_manifest = cluster.fmu_manifest

    def manifest_then_replace_the_plant(fmus):
        manifest = real_manifest(fmus)
        shutil.copyfile(loop_fmus["FeedthroughArm"], plant)
        return manifest

    monkeypatch.setattr(cluster, "fmu_manifest", manifest_then_replace_the_plant)
    argv = sweep_argv(write_spec(tmp_path), tmp_path / "sweep", fmus_dir, "--scheduler", client.scheduler.address)
    assert cli.main(argv) == exit_codes.EXIT_FAILED
    assert f"{len(DAMPING)} runs: 0 already done, {len(DAMPING)} run now ({len(DAMPING)} failed)" in \
        capsys.readouterr().out
    rows = whole_rows(tmp_path / "sweep")
    assert len(rows) == len(DAMPING) and {row["status"] for row in rows} == {sweep.ERROR}
    for row in rows:
        assert row["message"].startswith(f"FMU {plant.resolve()} on worker host ")
        assert "differs from the client's file (sha256 " in row["message"]

    monkeypatch.undo()
    stand_in_dir(loop_fmus, fmus_dir)
    assert cli.main([*argv, "--resume"]) == exit_codes.EXIT_OK
    assert_as_never_interrupted(tmp_path / "sweep", reference)
