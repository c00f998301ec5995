"""Run an FMU in this process with fmpy, recording its log messages (a test helper)."""
from __future__ import annotations

from ctypes import byref
from pathlib import Path
from typing import List, Sequence, Tuple

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy


class FmpyInstance:
    """One instantiated co-simulation slave of an FMU, extracted into `work_dir`."""

    def __init__(self, fmu: Path, work_dir: Path, instance_name: str = "test", logging_on: bool = True):
        self.unzip_dir = Path(extract(str(fmu), unzipdir=str(work_dir / f"{Path(fmu).stem}_{instance_name}")))
        self.model_description = read_model_description(str(self.unzip_dir))
        self.messages: List[Tuple[int, str, str]] = []
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._record)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self._callbacks))
        self.slave = FMU2Slave(guid=self.model_description.guid, unzipDirectory=str(self.unzip_dir),
                               modelIdentifier=self.model_description.coSimulation.modelIdentifier,
                               instanceName=instance_name)
        self.slave.instantiate(loggingOn=logging_on, callbacks=self._callbacks)

    def _record(self, env, instance_name, status, category, message):
        self.messages.append((status, (category or b"").decode(), message.decode()))

    def vr(self, name: str) -> int:
        return next(v.valueReference for v in self.model_description.modelVariables if v.name == name)

    def initialize(self, start_time: float = 0.0) -> None:
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def status_of(call, *args) -> int:
    """FMI status of a call through fmpy (fmpy raises for statuses above fmi2Warning)."""
    try:
        call(*args)
    except FMICallException as error:
        return error.status
    return 0


def run_sequence(fmu: Path, work_dir: Path, start: float, step: float, n_steps: int, runs: int,
                 inputs: Sequence[Tuple[int, float]], outputs: Sequence[int]) -> List[List[float]]:
    """The call sequence of tests/c_host/fmi_host.c, through fmpy: rows of [run, time, outputs...]."""
    fmu_instance = FmpyInstance(fmu, work_dir, instance_name="host", logging_on=False)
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
