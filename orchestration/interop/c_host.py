"""A minimal FMI 2.0 co-simulation host in C (``fmi_host.c``), compiled on the spot, for checking that
the FMUs run in a host without Python."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

from flexarm.fmus.c_compiler import find_c_compiler
from flexarm.orchestration.packaging.build import LOADER_SOURCE, compile_c

C_HOST_SOURCE = Path(__file__).resolve().parent / "fmi_host.c"


def compile_c_host(work_dir: Path) -> Optional[Path]:
    """Compile the C test host (`C_HOST_SOURCE`) into `work_dir`; None on other systems than Linux or
    without a C compiler."""
    compiler = find_c_compiler()
    if not sys.platform.startswith("linux") or compiler is None:
        return None
    output = Path(work_dir) / "fmi_host"
    compile_c("the C test host", compiler, ["-O1", "-I", LOADER_SOURCE.parent, "-o", output, C_HOST_SOURCE, "-ldl"])
    return output
