"""Early return from fmi3DoStep: what a model's `advance` returns, and the FMU loader's part of it.

FMI 3.0 (section 4.2, fmi3DoStep) lets an FMU end a step before t + h when the host instantiated
it with ``earlyReturnAllowed = fmi3True``: it returns with ``earlyReturn = fmi3True`` and the time
it reached in ``lastSuccessfulTime``, its state and outputs at that time. pythonfmu3's binary
drops earlyReturnAllowed and never sets earlyReturn, so the FMU's loader
(``fmus/loader/flexarm_loader3.c``) keeps the host's choice and fills the outputs: while its
fmi3DoStep runs, the slave asks it whether early return is allowed (`LoaderEarlyReturn.allowed`)
and tells it the time it stopped at (`LoaderEarlyReturn.report`). A model that stops early returns
`EarlyReturn` from `advance`; pythonfmu3's binary reads its ``status`` (fmi3OK) and
``terminateSimulation`` attributes. Without the loader (the slave used from Python, or pythonfmu3's
own binary) early return is never allowed.
"""
import ctypes
import os
from dataclasses import dataclass
from typing import Optional

from .fast_path import loader_path

ALLOWED_FUNCTION = "flexarm_loader3_early_return_allowed"
REPORT_FUNCTION = "flexarm_loader3_returned_early"


@dataclass(frozen=True)
class EarlyReturn:
    """`advance`'s result when the model stopped inside the step at `time` with its state there."""

    time: float
    terminateSimulation: bool = True   # the model asks the host to end the run (pythonfmu3's name)
    status: int = 0                    # fmi3OK: an early return is not a failure


class LoaderEarlyReturn:
    """The loader's early-return functions, found when first needed (the loader is loaded by then)."""

    def __init__(self, resources: Optional[str], model: str, platform: str) -> None:
        self._where = (resources, model, platform)
        self._library: Optional[ctypes.CDLL] = None
        self._looked = False

    def _functions(self) -> Optional[ctypes.CDLL]:
        if not self._looked:
            self._looked = True
            resources, model, platform = self._where
            if resources and hasattr(os, "RTLD_NOLOAD"):
                try:
                    library = ctypes.CDLL(str(loader_path(resources, model, platform)),
                                          mode=os.RTLD_NOLOAD | os.RTLD_NOW)
                    getattr(library, ALLOWED_FUNCTION).restype = ctypes.c_int
                    report = getattr(library, REPORT_FUNCTION)
                    report.restype, report.argtypes = ctypes.c_int, [ctypes.c_double]
                    self._library = library
                except (OSError, AttributeError):
                    self._library = None
        return self._library

    def allowed(self) -> bool:
        """Whether the host of the fmi3DoStep running now allowed early return."""
        library = self._functions()
        return library is not None and getattr(library, ALLOWED_FUNCTION)() == 1

    def report(self, time: float) -> bool:
        """Tell the loader the running fmi3DoStep stopped at `time`; whether it took it."""
        library = self._functions()
        return library is not None and getattr(library, REPORT_FUNCTION)(time) == 1
