"""The implicit master's communication steps in C: `implicit_master._ImplicitRun._step` (with the
interface solver and the predictor) over the FMUs' own fmi2 functions, many steps per call between
two output rows, without a Python call per FMI call or per evaluation of the model.

`ImplicitSteps` hands the C (``native/implicit_step.c``, whose header comment is its contract) the
buffers of the Python run: the ports' value references, input buffers and row positions
(`master.Port`), the followers' feedthrough buffers (`implicit_master._Feedthrough`), the output
row, the interface's positions and nominal values, and the addresses of each instance's
fmi2SetReal, fmi2GetReal, fmi2DoStep, fmi2GetFMUstate, fmi2SetFMUstate and fmi2FreeFMUstate taken
from the library fmpy loaded. What carries from step to step lives in numpy buffers here, laid out
as `_ImplicitRun.state` (`state`, `load`). The arithmetic is the Python path's in the same order,
with the small operations both share (`interface_solver.dot`, `matvec`, `inverse`), so the two give
the same numbers (a test compares them).

The library is compiled on first use (`flexarm.fmus.c_compiler`); without a C compiler, with
``FLEXARM_NO_NATIVE=1``, with an instance that is not FMI 2.0 or without interface values,
`ImplicitSteps.for_run` returns None and the run keeps its Python path.
"""
from __future__ import annotations

import ctypes
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from ...fmus import c_compiler
from .interface_solver import Predictor, pseudo_inverse
from .native_steps import HEADERS, SOURCE_DIR, Fmi2Port, fill_port, function_address

#: The calls of the result's `call`, in the order of implicit_step.c's IM_SET_REAL .. IM_FREE_STATE.
STATE_CALLS = ("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate")
CALLS = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal", *STATE_CALLS)
DONE, CALL_FAILED, ROW_NOT_FINITE, S_NOT_FINITE, MODEL_NOT_FINITE = range(5)
_P = ctypes.c_void_p
_PINV = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double))


class _Port(ctypes.Structure):
    """``im_port`` of implicit_step.c."""
    _fields_ = [("io", Fmi2Port), ("get_state", _P), ("set_state", _P), ("free_state", _P),
                ("ft_in", ctypes.c_size_t), ("ft_in_vr", _P), ("ft_in_buf", _P), ("ft_sources", _P),
                ("ft_out", ctypes.c_size_t), ("ft_out_vr", _P), ("ft_out_buf", _P), ("ft_targets", _P), ("state", _P)]


class _Result(ctypes.Structure):
    """``im_result`` of implicit_step.c."""
    _fields_ = [("steps", ctypes.c_long), ("reason", ctypes.c_int), ("port", ctypes.c_int), ("call", ctypes.c_int),
                ("status", ctypes.c_int)]


#: The per-step buffers of ``im_run`` after the carried state, and the index lists before it.
_INDEX_LISTS = ("first_sweep", "sensed", "trailing", "looped", "followers")
_STATE = ("S", "drift", "counts", "dG", "dG_known", "coupling", "switching", "solver_counts", "history",
          "history_len", "errors", "chosen")


class _Run(ctypes.Structure):
    """``im_run`` of implicit_step.c."""
    _fields_ = [("ports", _P), ("n_ports", ctypes.c_size_t), ("row", _P), ("prev", _P), ("base_row", _P),
                ("n_row", ctypes.c_size_t), ("n", ctypes.c_size_t), ("interface", _P),
                ("n_probes", ctypes.c_size_t), ("probes", _P),
                *[f for name in _INDEX_LISTS for f in ((name, _P), (f"n_{name}", ctypes.c_size_t))],
                ("nominal", _P), ("atol", _P), ("rtol", ctypes.c_double), ("drifting", _P), ("coefficients", _P),
                ("rule_lengths", _P), ("pinv", _PINV), *[(name, _P) for name in _STATE],
                ("U_b", _P), ("Y_b", _P), ("bad_U", _P), ("step_size", ctypes.c_double), ("stale", ctypes.c_int),
                ("trailed", ctypes.c_int), ("result", _P)]


def _declare(lib: ctypes.CDLL) -> None:
    lib.im_run_steps.restype = lib.im_take_step.restype = None
    lib.im_run_steps.argtypes = [_P, ctypes.c_double, ctypes.c_double, ctypes.c_long, ctypes.c_long, _P]
    lib.im_take_step.argtypes = [_P, ctypes.c_double, ctypes.c_double, _P]


#: ``library()``: the loaded ctypes library, or None without a C compiler
library = c_compiler.SharedLibrary(SOURCE_DIR / ("libflexarm_implicit" + c_compiler.LIBRARY_SUFFIX),
                                   [SOURCE_DIR / "implicit_step.c"], HEADERS, "the implicit master's step", _declare)


@_PINV
def _pinv(m, J, out) -> None:
    """`interface_solver.pseudo_inverse` of the m x m J into out: `inverse`'s fallback on a singular J
    (it raises nothing: an exception could not cross the C)."""
    np.ctypeslib.as_array(out, (m, m))[:] = pseudo_inverse(np.ctypeslib.as_array(J, (m, m)))


class Failure(NamedTuple):
    """Why a step ended the run: a `DONE` .. `MODEL_NOT_FINITE` reason, and for `CALL_FAILED` the
    index of the port, the fmi2 function and its status; `bad_U` the model's U (`MODEL_NOT_FINITE`)."""
    reason: int
    port: int
    function: str
    status: int
    bad_U: np.ndarray


class ImplicitSteps:
    """The C steps of the implicit run `run` (an `implicit_master._ImplicitRun`), sharing its row."""

    def __init__(self, lib: ctypes.CDLL, run):
        self._lib = lib
        torn, ports, n = run.torn, run.ports, len(run.interface)
        self._keep: List[object] = []      # every array the C structs point into

        def longs(values: Sequence[int]):
            array = (ctypes.c_long * max(len(values), 1))(*values)
            self._keep.append(array)
            return ctypes.addressof(array)

        def doubles(values) -> int:
            array = np.ascontiguousarray(values, float).copy()
            self._keep.append(array)
            return array.ctypes.data

        self._ports = (_Port * len(ports))()
        feedthrough = dict(zip(torn.followers, run.feedthrough))
        for i, (c_port, port) in enumerate(zip(self._ports, ports)):
            fill_port(c_port.io, port, self._keep)
            c_port.get_state, c_port.set_state, c_port.free_state = (
                function_address(port.unit.slave.dll, name) for name in STATE_CALLS)
            if i in feedthrough:
                ft = feedthrough[i]
                c_port.ft_in, c_port.ft_in_vr, c_port.ft_in_buf = ft.n_in, ctypes.addressof(ft.in_vr), \
                    ctypes.addressof(ft.in_buf)
                c_port.ft_sources = longs(ft.sources.tolist())
                c_port.ft_out, c_port.ft_out_vr, c_port.ft_out_buf = ft.n_out, ctypes.addressof(ft.out_vr), \
                    ctypes.addressof(ft.out_buf)
                c_port.ft_targets = longs(ft.targets.tolist())
        p = len(run.probes)
        self.buffers: Dict[str, np.ndarray] = {
            "S": np.zeros((p, n)), "drift": np.zeros(n), "counts": np.zeros(8), "dG": np.zeros((n, n)),
            "dG_known": np.zeros(1), "coupling": np.zeros((n, n)), "switching": np.zeros(n),
            "solver_counts": np.zeros(2), "history": np.zeros((Predictor.DEPTH, n)), "history_len": np.zeros(1),
            "errors": np.zeros((len(Predictor.RULES), n)), "chosen": np.zeros(n)}
        self.bad_U = np.zeros(n)
        self._step_buffers = [np.zeros(n), np.zeros(p), self.bad_U]
        c = self._run = _Run()
        c.ports, c.n_ports = ctypes.addressof(self._ports), len(ports)
        c.row, c.prev, c.base_row = (ctypes.addressof(b) for b in (run.row, run.prev, run.base_row))
        c.n_row, c.n = len(run.row), n
        c.interface, c.n_probes, c.probes = longs(run.interface.tolist()), p, longs(run.probes.tolist())
        for name, indices in zip(_INDEX_LISTS, (run.first_sweep, torn.sensed, torn.trailing, torn.looped,
                                                torn.followers)):
            setattr(c, name, longs(list(indices)))
            setattr(c, f"n_{name}", len(indices))
        c.nominal, c.atol, c.rtol = doubles(run.nominal), doubles(run.solver.atol), run.solver.rtol
        c.drifting = doubles(run.drifting)
        c.coefficients = doubles(Predictor.COEFFICIENTS)
        c.rule_lengths = doubles([len(rule) for rule in Predictor.RULES])
        c.pinv = _pinv
        for name in _STATE:
            setattr(c, name, self.buffers[name].ctypes.data)
        c.U_b, c.Y_b, c.bad_U = (b.ctypes.data for b in self._step_buffers)
        self._result = _Result()
        self.load(run.state())

    @classmethod
    def for_run(cls, run) -> Optional["ImplicitSteps"]:
        """The C steps of `run`, or None without the library, with an instance that is not FMI 2.0 or
        without interface values."""
        lib = library()
        if lib is None or not len(run.interface) or not all(port.unit.api == "fmi2" for port in run.ports):
            return None
        return cls(lib, run)

    # -- stepping ------------------------------------------------------------------------------------
    def run(self, t0: float, h: float, k0: int, n_steps: int) -> Tuple[int, Optional[Failure]]:
        """Steps k0 .. k0 + n_steps - 1 from t0 + k h (the row copied to the run's `prev` before each).
        Returns (steps completed, the failure of the next one or None)."""
        self._lib.im_run_steps(ctypes.byref(self._run), t0, h, k0, n_steps, ctypes.byref(self._result))
        return self._result.steps, self._failure()

    def take_step(self, t: float, h: float) -> Optional[Failure]:
        """One step from t by h; its failure or None."""
        self._lib.im_take_step(ctypes.byref(self._run), t, h, ctypes.byref(self._result))
        return self._failure()

    def _failure(self) -> Optional[Failure]:
        r = self._result
        if r.reason == DONE:
            return None
        function = CALLS[r.call] if r.reason == CALL_FAILED else ""
        return Failure(r.reason, r.port, function, r.status, self.bad_U.copy())

    # -- the state carried from step to step (`_ImplicitRun.state`'s names and layout) ----------------
    def state(self) -> Dict[str, np.ndarray]:
        b = self.buffers
        known = b["dG_known"][0] != 0.0
        return {"S": b["S"].copy(), "drift": b["drift"].copy(), "counts": b["counts"].copy(),
                "solver.dG": b["dG"].copy() if known else np.full_like(b["dG"], np.nan),
                "solver.dG_known": b["dG_known"].copy(), "solver.coupling": b["coupling"].copy(),
                "solver.switching": b["switching"].copy(), "solver.counts": b["solver_counts"].copy(),
                "predictor.history": b["history"][:int(b["history_len"][0])].copy(),
                "predictor.errors": b["errors"].copy(), "predictor.chosen": b["chosen"].copy()}

    def load(self, state: Dict[str, np.ndarray]) -> None:
        b = self.buffers
        for name, key in (("S", "S"), ("drift", "drift"), ("counts", "counts"), ("dG_known", "solver.dG_known"),
                          ("coupling", "solver.coupling"), ("switching", "solver.switching"),
                          ("solver_counts", "solver.counts"), ("errors", "predictor.errors"),
                          ("chosen", "predictor.chosen")):
            b[name][...] = state[key]
        b["dG"][...] = state["solver.dG"] if state["solver.dG_known"][0] else 0.0
        history = state["predictor.history"]
        b["history"][:len(history)] = history
        b["history_len"][0] = len(history)
