"""One command at a time in an output folder: a lock on ``DIR/.flexarm.lock`` that names its owner.

`flexarm sweep` and `flexarm reproduce` append to and rewrite files in their ``--out`` folder; two of
them writing into one folder at once would mix their results. `output_lock` takes an exclusive
``flock`` on ``DIR/.flexarm.lock`` without waiting (atomic: of two commands starting together exactly
one gets it) and writes its process id, host, command and start time into the file, so that the
command it refuses can say who holds the folder. The kernel drops the lock when its process ends,
however it ends: a command killed with SIGKILL leaves a file whose lock the next command simply takes
over. On release the file is emptied but kept (removing it would let a third command lock a new file
while a second still holds the old one).
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from flexarm.orchestration.errors import ConfigurationError, ResultsWriteError

LOCK_NAME = ".flexarm.lock"


def _holder(handle: IO[str]) -> str:
    """Who holds the lock, as written into the file by its owner."""
    handle.seek(0)
    try:
        owner = json.loads(handle.read() or "{}")
    except ValueError:
        owner = {}
    if not isinstance(owner, dict) or "pid" not in owner:
        return "another command"
    return (f"{owner.get('command', 'another command')} (process {owner['pid']} on {owner.get('host')}, "
            f"since {owner.get('since')})")


@contextmanager
def output_lock(out_dir: Path, command: str) -> Iterator[Path]:
    """Hold the lock of `out_dir` for `command` (e.g. ``"flexarm sweep"``) during the ``with`` block.

    Yields the lock file's path; raises ConfigurationError (nothing written) when another live process
    holds the folder, ResultsWriteError when the owner cannot be written into the file (a full disk)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / LOCK_NAME
    handle = open(path, "a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigurationError(f"{out_dir} is in use by {_holder(handle)}; wait for it to end or choose "
                                     f"another --out") from None
        owner = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                 "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        try:        # unbuffered, so that a full disk fails here and not again when the file is closed
            os.ftruncate(handle.fileno(), 0)
            os.write(handle.fileno(), json.dumps(owner).encode())
        except OSError as error:
            raise ResultsWriteError(path, error) from None
        try:
            yield path
        finally:
            os.ftruncate(handle.fileno(), 0)
            fcntl.flock(handle, fcntl.LOCK_UN)
    finally:
        handle.close()
