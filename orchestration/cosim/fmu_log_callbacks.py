"""FMI 2.0 callbacks that deliver each FMU instance's log messages to that instance's own logger.

FMUs log printf-style (a format string and variadic arguments), which ctypes callbacks cannot
receive, so fmpy formats them in a native proxy (``fmpy.logging.addLoggerProxy``). That proxy keeps one
Python logger per process, the one registered last: when several instances each register their own
logger, every instance's messages reach the newest instance's logger, and a fault message quotes
the wrong FMU or none.

`InstanceCallbacks` therefore registers one shared Python logger, the routing's dispatcher, for every
instance, and gives each instance a ``componentEnvironment`` of its own (a number). FMI 2.0 requires
an FMU to pass that value back with every message, so the dispatcher finds the instance's logger by
it. Messages with an unknown ``componentEnvironment`` (an instance on fmpy's default callbacks, whose
proxy now reaches the dispatcher too) are printed as fmpy's default logger prints them.

The routing (dispatcher, table and numbering) is one per process, kept in ``sys.modules`` under
`ROUTING`, because the proxy is: the closed-loop FMU (`interop.closed_loop_slave`) runs a copy of
this module in the host's interpreter, and with a table per copy, each copy's instances would
take the proxy from the other's and number theirs from 1 too.
"""
from __future__ import annotations

import itertools
import sys
import types
import weakref
from ctypes import byref
from typing import Any, Callable, Dict, Optional

from fmpy import calloc, free
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    printLogMessage,
)
from fmpy.logging import addLoggerProxy

#: A Python FMI logger: (componentEnvironment, instanceName, status, category, message), texts as bytes.
Logger = Callable[[Optional[int], bytes, int, bytes, bytes], None]

ROUTING = "flexarm_fmu_log_routing"


def _routing() -> Dict[str, Any]:
    """The process's routing of log messages (module docstring), made on first use: the dispatcher,
    the table {componentEnvironment: callbacks} and the numbering."""
    routing = sys.modules.get(ROUTING)
    if routing is None:
        routing = types.ModuleType(ROUTING, "FMU log messages by componentEnvironment (flexarm cosim.fmu_log_callbacks)")
        instances: Dict[int, "weakref.ref[InstanceCallbacks]"] = {}

        def dispatch(environment, instance_name, status, category, message):
            callbacks = instances.get(environment)
            target = callbacks() if callbacks is not None else None
            if target is None:
                printLogMessage(environment, instance_name, status, category, message)
            else:
                target.logger(environment, instance_name, status, category, message)

        vars(routing).update(instances=instances, environments=itertools.count(1),
                             dispatch=fmi2CallbackLoggerTYPE(dispatch))
        sys.modules[ROUTING] = routing
    return vars(routing)


class InstanceCallbacks:
    """The ``fmi2CallbackFunctions`` (`functions`) of one FMU instance, whose messages go to `logger`.

    Keep this object as long as the instance lives (FMI 2.0: the callbacks stay valid until
    fmi2FreeInstance); its routing entry goes away with it.
    """

    def __init__(self, logger: Logger):
        routing = _routing()
        self.logger = logger
        self.environment = next(routing["environments"])
        self.functions = fmi2CallbackFunctions()
        self.functions.logger = routing["dispatch"]
        self.functions.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.functions.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.functions.componentEnvironment = self.environment
        # Re-registers the dispatcher as the proxy's logger, should another caller have replaced it.
        addLoggerProxy(byref(self.functions))
        environment = self.environment
        instances = routing["instances"]
        instances[environment] = weakref.ref(self, lambda _: instances.pop(environment, None))
