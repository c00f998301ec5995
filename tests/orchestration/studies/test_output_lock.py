"""The output-folder lock: one holder at a time, named in the refusal, released on exit, taken over after
its process was killed."""
import json
import os
import signal
import subprocess
import sys

import pytest

from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies.output_lock import LOCK_NAME, output_lock

HOLD = """
import sys, time
from flexarm.orchestration.studies.output_lock import output_lock
with output_lock(sys.argv[1], "flexarm sweep"):
    print("locked", flush=True)
    time.sleep(60)
"""


def _holder(out_dir):
    process = subprocess.Popen([sys.executable, "-c", HOLD, str(out_dir)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "locked"
    return process


def test_a_second_command_is_refused_with_the_owner_named(tmp_path):
    process = _holder(tmp_path)
    try:
        with pytest.raises(ConfigurationError, match=rf"in use by flexarm sweep \(process {process.pid} on "):
            with output_lock(tmp_path, "flexarm reproduce"):
                pass
    finally:
        process.kill()
        process.wait()


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path):
    process = _holder(tmp_path)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == process.pid     # left behind
    with output_lock(tmp_path, "flexarm reproduce") as path:
        assert json.loads(path.read_text())["pid"] == os.getpid()


def test_released_on_exit_also_after_an_exception(tmp_path):
    with pytest.raises(RuntimeError):
        with output_lock(tmp_path, "flexarm sweep"):
            raise RuntimeError("a failure inside")
    assert (tmp_path / LOCK_NAME).read_text() == ""
    with output_lock(tmp_path, "flexarm sweep"):
        pass


RACE = """
import sys, time
from flexarm.orchestration.errors import ConfigurationError
from flexarm.orchestration.studies.output_lock import output_lock
try:
    with output_lock(sys.argv[1], "flexarm sweep"):
        print("locked", flush=True)
        time.sleep(5)
except ConfigurationError:
    print("refused", flush=True)
"""


def test_of_commands_starting_together_exactly_one_gets_the_lock(tmp_path):
    processes = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path)], stdout=subprocess.PIPE, text=True)
                 for _ in range(4)]
    answers = [p.stdout.readline().strip() for p in processes]
    for p in processes:
        p.kill()
        p.wait()
    assert sorted(answers) == ["locked", "refused", "refused", "refused"]


def test_reproduce_refuses_a_folder_in_use(tmp_path):
    from flexarm.orchestration.studies.reproduce import reproduce
    process = _holder(tmp_path)
    try:
        with pytest.raises(ConfigurationError, match="in use by flexarm sweep"):
            reproduce(tmp_path, None)
        assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_NAME]        # nothing written
    finally:
        process.kill()
        process.wait()
