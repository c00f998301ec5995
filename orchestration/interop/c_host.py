"""Minimal co-simulation hosts in C, FMI 2.0 (``fmi_host.c``) and FMI 3.0 (``fmi3_host.c``), compiled on
the spot (`compile_c_host`, `compile_c_host3`) and run on an extracted FMU (`run_c_host`), for checking
that the FMUs run in a host without Python; their output read back (`host_rows`, `host_log`, `host_stop`).

`run_c_host` takes the same arguments for both versions: value references of the description the
master and the checks use, which for an FMI 3.0 FMU is its element view (`cosim.fmi3_elements`); it
hands the FMI 3.0 host whole arrays to set (the elements given written into the arrays' start values)
and the elements to read as (array, position, size), so that both hosts print the same rows."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from fmpy.model_description import ModelDescription

from flexarm.fmus.c_compiler import find_c_compiler
from flexarm.orchestration.cosim.fmi3_elements import ElementView, start_images
from flexarm.orchestration.cosim.stopped_by_discard import Log
from flexarm.orchestration.errors import CheckFailed
from flexarm.orchestration.packaging.build import LOADER_SOURCE, compile_c
from flexarm.orchestration.packaging.fmi3_build import FMI3_HEADERS

C_HOST_SOURCE = Path(__file__).resolve().parent / "fmi_host.c"
C_HOST3_SOURCE = Path(__file__).resolve().parent / "fmi3_host.c"
#: Exit status of the C hosts when a step returned another status than OK, and what they print then
#: and for every message of the FMU (see fmi_host.c, fmi3_host.c).
HOST_STOPPED = 3
HOST_STOP = re.compile(r"^stopped: fmi[23]DoStep\((?P<time>[^,]+), [^)]+\) returned status (?P<status>\d+)$", re.M)
#: The FMI 3.0 host's line for a step that returned early (`run_c_host` with early_return).
HOST_EARLY_RETURN = re.compile(r"^stopped: fmi3DoStep\((?P<time>[^,]+), [^)]+\) returned early at (?P<last>\S+) "
                               r"\(terminateSimulation = (?P<terminate>[01])\)$", re.M)
#: The FMI 3.0 host's environment variable that makes it instantiate with earlyReturnAllowed.
EARLY_RETURN_SETTING = "FLEXARM_HOST_EARLY_RETURN"
HOST_MESSAGE = re.compile(r"^\[[^|\]]*\|(?P<status>\d+)\|[^\]]*\] (?P<text>.*)$")


def compile_c_host(work_dir: Path, source: Path = C_HOST_SOURCE, headers: Path = LOADER_SOURCE.parent) -> Optional[Path]:
    """Compile the C test host `source` (FMI headers in `headers`) into `work_dir`; None on other systems
    than Linux or without a C compiler."""
    compiler = find_c_compiler()
    if not sys.platform.startswith("linux") or compiler is None:
        return None
    output = Path(work_dir) / source.stem
    compile_c(f"the C test host {source.name}", compiler, ["-O1", "-I", headers, "-o", output, source, "-ldl"])
    return output


def compile_c_host3(work_dir: Path) -> Optional[Path]:
    """Compile the FMI 3.0 C test host (`C_HOST3_SOURCE`), as `compile_c_host`."""
    return compile_c_host(work_dir, C_HOST3_SOURCE, FMI3_HEADERS)


def python_free_environment() -> Dict[str, str]:
    """This process's environment without what would hand a child process Python's location."""
    return {key: value for key, value in os.environ.items()
            if key not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "VIRTUAL_ENV")}


def run_c_host(host: Path, unzip_dir: Path, md: ModelDescription, start: float, step: float, n_steps: int,
               runs: int, inputs: Sequence[Tuple[int, float]], outputs: Sequence[int],
               rejected: Sequence[Tuple[int, float]] = (), environment: Optional[Dict[str, str]] = None,
               timeout: float = 300.0, early_return: bool = False) -> subprocess.CompletedProcess:
    """Run a C host (`compile_c_host`: the FMI 2.0 one for an FMI 2.0 `md`, the FMI 3.0 one for an
    `ElementView`) on an extracted FMU, without Python in its environment unless `environment` says
    otherwise. inputs: (value reference, value) set before every step; outputs: value references
    read; rejected: (value reference, value) each of which must be refused with an error status;
    early_return: the FMI 3.0 host instantiates with earlyReturnAllowed (`host_early_return`)."""
    if isinstance(md, ElementView):
        variables = [",".join(_fmi3_arrays(md, inputs)) or "-",
                     ",".join(f"{md.elements[vr].vr}:{md.elements[vr].position}:{md.elements[vr].size}"
                              for vr in outputs) or "-"]
        refused = [",".join(_fmi3_arrays(md, [assignment])[0] for assignment in rejected)] if rejected else []
    else:
        variables = [",".join(f"{vr}={value!r}" for vr, value in inputs) or "-",
                     ",".join(str(vr) for vr in outputs) or "-"]
        refused = [",".join(f"{vr}={value!r}" for vr, value in rejected)] if rejected else []
    arguments = [str(host), str(unzip_dir), md.coSimulation.modelIdentifier, md.guid, repr(start), repr(step),
                 str(n_steps), str(runs), *variables, *refused]
    env = dict(python_free_environment() if environment is None else environment)
    if early_return:
        env[EARLY_RETURN_SETTING] = "1"
    return subprocess.run(arguments, capture_output=True, text=True, timeout=timeout, env=env)


def _fmi3_arrays(view: ElementView, assignments: Sequence[Tuple[int, float]]) -> List[str]:
    """The FMI 3.0 host's "vr=v:v:..." of every array an element of `assignments` belongs to: its
    start values with the elements given written in."""
    images = start_images(view)
    touched: Dict[int, None] = {}
    for vr, value in assignments:
        element = view.elements[vr]
        images[element.vr][element.position] = value
        touched[element.vr] = None
    return [f"{array}=" + ":".join(repr(float(value)) for value in images[array]) for array in touched]


def host_rows(result: subprocess.CompletedProcess) -> np.ndarray:
    """The host's CSV output as rows of [run, time, outputs...]."""
    lines = result.stdout.strip().splitlines()[1:]
    rows = [[float(field) for field in line.split(",")] for line in lines]
    return np.array(rows, dtype=float) if rows else np.empty((0, 2))


def host_log(result: subprocess.CompletedProcess) -> Log:
    """(status, message) of the FMU's messages in the host's stderr."""
    return [(int(match["status"]), match["text"]) for match in map(HOST_MESSAGE.match, result.stderr.splitlines())
            if match]


def host_early_return(result: subprocess.CompletedProcess) -> Optional[Tuple[float, float, bool]]:
    """(communication point, lastSuccessfulTime, terminateSimulation) of the step that returned early
    and stopped the FMI 3.0 host, or None if none did."""
    match = HOST_EARLY_RETURN.search(result.stderr)
    return None if match is None else (float(match["time"]), float(match["last"]), match["terminate"] == "1")


def host_stop(result: subprocess.CompletedProcess) -> Tuple[float, int]:
    """(communication point, status) of the step that stopped the host (exit status HOST_STOPPED)."""
    match = HOST_STOP.search(result.stderr)
    if match is None:
        raise CheckFailed(f"the host stopped without saying where: {result.stderr.strip()[-500:]}")
    return float(match["time"]), int(match["status"])
