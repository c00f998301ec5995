"""The exception types every layer of `flexarm.orchestration` raises, and the statuses a run ends with.

A run that ends is a result, whatever its status; an exception means the run could not start
(`ConfigurationError`, `BuildError`) or a check found a problem (`CheckFailed`). Exceptions that carry
the state of one mechanism stay beside it: `cosim.fmu_unit.FmuCallError` (an FMI call above
fmi2Warning), `cosim.master.StepFault` and `cosim.stopped_by_discard.StoppedByDiscard`.
"""

#: How a run ended. ``diverged`` is a result of the loop (non-finite or out-of-model outputs, or an
#: FMU's fmi2Discard with a reason), ``failed`` an FMU error, ``not run`` a run a study never started.
COMPLETED, DIVERGED, FAILED, INTERRUPTED, NOT_RUN = "completed", "diverged", "failed", "interrupted", "not run"


class ConfigurationError(Exception):
    """A mistake in the description of a run, found before anything runs; the message is one line."""


class BuildError(RuntimeError):
    """An FMU could not be built."""


class ResultsWriteError(Exception):
    """Writing a results file failed (a full disk, a folder gone): the message names the file and says
    what of it is kept (whole rows only)."""

    def __init__(self, path, error: OSError, kept: str = ""):
        super().__init__(f"writing {path} failed: {error.strerror or error}" + (f"; {kept}" if kept else ""))
        self.path = path


class CheckFailed(Exception):
    """A check found a problem (the message says which)."""


class StepFailed(Exception):
    """A step returned a status that is not an FMU's discard with a reason (the message says which)."""
