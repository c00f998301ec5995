"""Test helpers around fmpy: the FMI status of a call, the C host's call sequence through fmpy, and
the counters of what an FMU's loader served."""
from __future__ import annotations

import ctypes
from pathlib import Path
from typing import List, Sequence, Tuple

from fmpy.fmi1 import FMICallException

from flexarm.orchestration.interop.check import FmpyInstance


def status_of(call, *args) -> int:
    """FMI status of a call through fmpy (fmpy raises for statuses above fmi2Warning)."""
    try:
        call(*args)
    except FMICallException as error:
        return error.status
    return 0


def run_sequence(fmu: Path, work_dir: Path, start: float, step: float, n_steps: int, runs: int,
                 inputs: Sequence[Tuple[int, float]], outputs: Sequence[int]) -> List[List[float]]:
    """The call sequence of orchestration/interop/fmi_host.c, through fmpy: rows of [run, time, outputs...]."""
    fmu_instance = FmpyInstance(fmu, work_dir, instance_name="host")
    slave, rows = fmu_instance.slave, []
    for run in range(runs):
        if run > 0:
            slave.reset()
        fmu_instance.initialize(start)
        for k in range(n_steps + 1):
            if k > 0:
                if inputs:
                    slave.setReal([vr for vr, _ in inputs], [value for _, value in inputs])
                slave.doStep(start + (k - 1) * step, step)
            values = slave.getReal(list(outputs)) if outputs else []
            rows.append([float(run), start + k * step, *values])
        slave.terminate()
    slave.freeInstance()
    return rows


def loader_counts(fmu: FmpyInstance, function: str, n: int) -> Tuple[int, ...]:
    """The `n` counters the FMU's loader keeps for the instance, as its export `function`
    (``flexarm_loader_served``, ``flexarm_loader_served_states``) reports them."""
    counts = (ctypes.c_ulonglong * n)()
    served = getattr(fmu.slave.dll, function)
    served.restype, served.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(ctypes.c_ulonglong)]
    assert served(fmu.slave.component, counts) == 1
    return tuple(counts)
