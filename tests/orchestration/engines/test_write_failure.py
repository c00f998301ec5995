"""A full disk while results are written: the run ends with status failed and a message naming the file,
the CLI exits 1 with one line, and results.csv keeps whole rows only, readable."""
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy.util import read_csv

from flexarm.orchestration.cosim import recorder
from flexarm.orchestration.engines.runner import RESULTS_CSV, find_fmus, run_scenario
from flexarm.orchestration.engines.scenarios import make_scenario
from flexarm.orchestration.packaging.stand_ins import stand_in_dir


@pytest.fixture(scope="module")
def stand_ins(loop_fmus, tmp_path_factory):
    return stand_in_dir(loop_fmus, tmp_path_factory.mktemp("write_failure_fmus"))


def _assert_whole_rows(csv_path: Path, t_end: float):
    lines = csv_path.read_text().splitlines()
    width = len(lines[0].split(","))
    assert all(len(line.split(",")) == width for line in lines[1:])
    table = read_csv(str(csv_path))
    assert table["time"][-1] == t_end


def test_a_failed_write_keeps_whole_rows_and_names_the_file(stand_ins, tmp_path, monkeypatch):
    monkeypatch.setattr(recorder, "_BUFFER_BYTES", 4000)
    real_write, calls = os.write, []

    def write_until_full(fd, data):
        """The fourth chunk fills the disk half-way (a short write), the next call finds it full."""
        calls.append(len(data))
        if len(calls) == 4:
            return real_write(fd, bytes(data)[: len(data) // 2])
        if len(calls) > 4:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(recorder.os, "write", write_until_full)
    scenario = make_scenario(1, "proposed", stop_time=1.0, step=1e-3, output_interval=1e-3)
    metrics = run_scenario(scenario, tmp_path, fmus=find_fmus(stand_ins))
    assert metrics["status"] == "failed"
    assert f"writing {tmp_path / RESULTS_CSV} failed: No space left on device" in metrics["message"]
    assert 0 < metrics["t_end"] < 1.0
    assert f"rows up to t = {metrics['t_end']!r} s are kept" in metrics["message"]
    _assert_whole_rows(tmp_path / RESULTS_CSV, metrics["t_end"])
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "failed"
    assert not list(tmp_path.glob(".*.part"))


def test_flexarm_run_on_a_full_filesystem(stand_ins, small_filesystem):
    out = small_filesystem / "run"
    done = subprocess.run([sys.executable, "-m", "flexarm.orchestration.cli", "run", "--case", "1", "--controller",
                           "proposed", "--stop-time", "20", "--step", "1e-3", "--output-interval", "1e-3", "--quiet",
                           "--fmus", str(stand_ins), "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    said = (done.stdout + done.stderr).strip().splitlines()
    assert [line for line in said if f"writing {out}/" in line and "No space left on device" in line]
    metrics_file = out / "metrics.json"
    t_end = json.loads(metrics_file.read_text())["t_end"] if metrics_file.is_file() else None
    table = read_csv(str(out / RESULTS_CSV))
    assert 0 < table["time"][-1] < 20
    if t_end is not None:
        assert table["time"][-1] == t_end
