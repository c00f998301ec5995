"""The Gauss-Seidel master's steps in C: the loop of `master.macro_step` over the FMUs' own fmi2
functions, for the steps between two output rows, without a Python call per FMI call.

`GaussSeidelSteps` hands the C loop (``native/gauss_seidel.c``, whose header comment is its
contract) the same buffers the Python `master.Port` uses: value references, input buffers, the
row positions that feed them and the instance's slice of the output row, and the addresses of the
instance's fmi2SetReal, fmi2DoStep and fmi2GetReal taken from the library fmpy loaded. The calls
and their order are those of the Python loop, so the results are the same bit for bit (a test
checks it); `run` returns how far it got and, when a call failed, the port and the exception from
which the master makes the `master.StepFault` the Python loop raises, so the master ends the run
with the same status and message. `Fmi2Port` and `fill_port` (``native/fmi2_port.h``) describe an
instance to C for the implicit master's steps too (`implicit_native`).

The library is compiled on first use (`flexarm.fmus.c_compiler`); without a C compiler, or with
``FLEXARM_NO_NATIVE=1``, `GaussSeidelSteps.for_ports` returns None and the master keeps its Python
loop. FMI 2.0 instances only.
"""
from __future__ import annotations

import ctypes
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

from fmpy.fmi1 import FMICallException

from ...fmus import c_compiler

SOURCE_DIR = Path(__file__).resolve().parent / "native"
SOURCES = [SOURCE_DIR / "gauss_seidel.c"]
HEADERS = [SOURCE_DIR / "fmi2_port.h"]
CALLS = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")
DONE, CALL_FAILED, NOT_FINITE = 0, 1, 2


class Fmi2Port(ctypes.Structure):
    """``fmi2_port`` of native/fmi2_port.h: one instance as the masters' C steps see it."""
    _fields_ = [("component", ctypes.c_void_p), ("set_real", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
                ("do_step", ctypes.c_void_p), ("n_in", ctypes.c_size_t), ("in_vr", ctypes.c_void_p),
                ("in_buf", ctypes.c_void_p), ("feeds", ctypes.c_void_p), ("n_out", ctypes.c_size_t),
                ("out_vr", ctypes.c_void_p), ("offset", ctypes.c_long), ("no_set_fmu_state_prior", ctypes.c_int)]


class _Result(ctypes.Structure):
    """``gs_result`` of gauss_seidel.c."""
    _fields_ = [("steps", ctypes.c_long), ("reason", ctypes.c_int), ("port", ctypes.c_int), ("call", ctypes.c_int),
                ("status", ctypes.c_int)]


def _declare(lib: ctypes.CDLL) -> None:
    lib.gs_run.restype = None
    lib.gs_run.argtypes = [ctypes.POINTER(Fmi2Port), ctypes.c_size_t, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                           ctypes.c_double, ctypes.c_double, ctypes.c_long, ctypes.c_long, ctypes.POINTER(_Result)]


#: ``library()``: the loaded ctypes library, or None without a C compiler
library = c_compiler.SharedLibrary(SOURCE_DIR / ("libflexarm_master" + c_compiler.LIBRARY_SUFFIX), SOURCES, HEADERS,
                                   "the Gauss-Seidel master's loop", _declare)


def function_address(dll, name: str) -> int:
    """The address of the function `name` of the library `dll` (as fmpy loaded it)."""
    return ctypes.cast(getattr(dll, name), ctypes.c_void_p).value or 0


def fill_port(c_port: Fmi2Port, port, keep: List[object]) -> None:
    """Point `c_port` at the `master.Port` `port`'s instance, functions and buffers; the arrays made
    for it are appended to `keep`, which must live as long as `c_port` is used."""
    dll = port.unit.slave.dll
    feeds = (ctypes.c_long * max(port.n_in, 1))(*[j for _, j in port.feeds])
    keep.append(feeds)
    c_port.component = port.component
    c_port.set_real, c_port.do_step, c_port.get_real = (function_address(dll, name) for name in CALLS)
    c_port.n_in, c_port.in_vr, c_port.in_buf = port.n_in, ctypes.addressof(port.in_vr), ctypes.addressof(port.in_buf)
    c_port.feeds = ctypes.addressof(feeds)
    c_port.n_out, c_port.out_vr, c_port.offset = port.n_out, ctypes.addressof(port.out_vr), port.offset
    c_port.no_set_fmu_state_prior = port.no_earlier_state


class GaussSeidelSteps:
    """The C loop over `ports` (`master.Port`, in visiting order) sharing the output row `row`."""

    def __init__(self, lib: ctypes.CDLL, ports: Sequence, row, previous):
        self._lib, self.ports, self.row, self.previous = lib, list(ports), row, previous
        self._keep: List[object] = []      # the feed arrays the C structs point into
        self._c_ports = (Fmi2Port * len(ports))()
        for c_port, port in zip(self._c_ports, ports):
            fill_port(c_port, port, self._keep)
        self._result = _Result()

    @classmethod
    def for_ports(cls, ports: Sequence, row, previous) -> Optional["GaussSeidelSteps"]:
        """The C loop for `ports`, or None without the library or with an instance that is not FMI 2.0."""
        lib = library()
        if lib is None or not all(port.unit.api == "fmi2" for port in ports):
            return None
        return cls(lib, ports, row, previous)

    def run(self, t0: float, h: float, k0: int,
            n_steps: int) -> Tuple[int, int, Optional[Tuple[int, FMICallException]]]:
        """Steps k0 .. k0 + n_steps - 1 from t0 + k h. Returns (steps completed, DONE / CALL_FAILED /
        NOT_FINITE, (index of the port, FMICallException) of a failed call or None); `previous` then
        holds the row before the last step tried."""
        r = self._result
        self._lib.gs_run(self._c_ports, len(self.ports), ctypes.addressof(self.row), ctypes.addressof(self.previous),
                         len(self.row), t0, h, k0, n_steps, ctypes.byref(r))
        failed = (r.port, FMICallException(CALLS[r.call], r.status)) if r.reason == CALL_FAILED else None
        return r.steps, r.reason, failed
