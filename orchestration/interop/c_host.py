"""A minimal FMI 2.0 co-simulation host in C (``fmi_host.c``), compiled on the spot (`compile_c_host`)
and run on an extracted FMU (`run_c_host`), for checking that the FMUs run in a host without Python;
its output read back (`host_rows`, `host_log`, `host_stop`)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
from fmpy.model_description import ModelDescription

from flexarm.fmus.c_compiler import find_c_compiler
from flexarm.orchestration.cosim.stopped_by_discard import Log
from flexarm.orchestration.errors import CheckFailed
from flexarm.orchestration.packaging.build import LOADER_SOURCE, compile_c

C_HOST_SOURCE = Path(__file__).resolve().parent / "fmi_host.c"
#: Exit status of the C host when a step returned another status than fmi2OK, and what it prints then
#: and for every message of the FMU (see fmi_host.c).
HOST_STOPPED = 3
HOST_STOP = re.compile(r"^stopped: fmi2DoStep\((?P<time>[^,]+), [^)]+\) returned status (?P<status>\d+)$", re.M)
HOST_MESSAGE = re.compile(r"^\[[^|\]]*\|(?P<status>\d+)\|[^\]]*\] (?P<text>.*)$")


def compile_c_host(work_dir: Path) -> Optional[Path]:
    """Compile the C test host (`C_HOST_SOURCE`) into `work_dir`; None on other systems than Linux or
    without a C compiler."""
    compiler = find_c_compiler()
    if not sys.platform.startswith("linux") or compiler is None:
        return None
    output = Path(work_dir) / "fmi_host"
    compile_c("the C test host", compiler, ["-O1", "-I", LOADER_SOURCE.parent, "-o", output, C_HOST_SOURCE, "-ldl"])
    return output


def python_free_environment() -> Dict[str, str]:
    """This process's environment without what would hand a child process Python's location."""
    return {key: value for key, value in os.environ.items()
            if key not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "VIRTUAL_ENV")}


def run_c_host(host: Path, unzip_dir: Path, md: ModelDescription, start: float, step: float, n_steps: int,
               runs: int, inputs: Sequence[Tuple[int, float]], outputs: Sequence[int],
               rejected: Sequence[Tuple[int, float]] = (), environment: Optional[Dict[str, str]] = None,
               timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run the C host (`C_HOST_SOURCE`) on an extracted FMU, without Python in its
    environment unless `environment` says otherwise."""
    arguments = [str(host), str(unzip_dir), md.coSimulation.modelIdentifier, md.guid, repr(start), repr(step),
                 str(n_steps), str(runs), ",".join(f"{vr}={value!r}" for vr, value in inputs) or "-",
                 ",".join(str(vr) for vr in outputs) or "-"]
    if rejected:
        arguments.append(",".join(f"{vr}={value!r}" for vr, value in rejected))
    return subprocess.run(arguments, capture_output=True, text=True, timeout=timeout,
                          env=python_free_environment() if environment is None else environment)


def host_rows(result: subprocess.CompletedProcess) -> np.ndarray:
    """The host's CSV output as rows of [run, time, outputs...]."""
    lines = result.stdout.strip().splitlines()[1:]
    rows = [[float(field) for field in line.split(",")] for line in lines]
    return np.array(rows, dtype=float) if rows else np.empty((0, 2))


def host_log(result: subprocess.CompletedProcess) -> Log:
    """(status, message) of the FMU's messages in the host's stderr."""
    return [(int(match["status"]), match["text"]) for match in map(HOST_MESSAGE.match, result.stderr.splitlines())
            if match]


def host_stop(result: subprocess.CompletedProcess) -> Tuple[float, int]:
    """(communication point, status) of the step that stopped the host (exit status HOST_STOPPED)."""
    match = HOST_STOP.search(result.stderr)
    if match is None:
        raise CheckFailed(f"the host stopped without saying where: {result.stderr.strip()[-500:]}")
    return float(match["time"]), int(match["status"])
