"""The closed loop and the monolithic engine's integration loop in C (``native/``), loaded with ctypes.

``native/closed_loop.c`` is the C twin of `closed_loop.ClosedLoop`'s right-hand side, switching functions,
divergence rule and recorded signals (with the controllers' laws, ``fmus/controller/native/nn_laws.c``, and
the trajectory, ``fmus/reference/native/trajectory.c``, compiled in, and the plant's generated terms called
in the plant's own library); ``native/loop_integrator.c``
is the twin of `monolithic`'s integration with scipy's RK45. The library is compiled on first use into the
cache of `flexarm.fmus.c_compiler` (the engine is not an FMU: nothing is bundled); without a C compiler
`compiled` gives None and the engine runs its Python twins.
"""
from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from flexarm.fmus import c_compiler
from flexarm.fmus.controller import native_library as controller_library
from flexarm.fmus.plant import native_library as plant_library
from flexarm.fmus.reference import native_library as trajectory_library
from flexarm.orchestration.engines.scenarios import CONTROLLER, PLANT, TRAJECTORY
from flexarm.orchestration.errors import ConfigurationError

SOURCE_DIR = Path(__file__).resolve().parent / "native"
SOURCES = (controller_library.SOURCE_DIR / "nn_laws.c", trajectory_library.SOURCE_DIR / "trajectory.c",
           SOURCE_DIR / "closed_loop.c", SOURCE_DIR / "loop_integrator.c")
HEADERS = (*plant_library.HEADERS, *controller_library.HEADERS, *trajectory_library.HEADERS,
           SOURCE_DIR / "closed_loop.h")
INCLUDE_DIRS = (plant_library.SOURCE_DIR, controller_library.SOURCE_DIR, trajectory_library.SOURCE_DIR, SOURCE_DIR)
LIBRARY_NAME = "libflexarm_loop" + c_compiler.LIBRARY_SUFFIX

#: Statuses of ``cl_advance`` (loop_integrator.c).
RUNNING, FINISHED, EVENT, DIVERGED, FAILED, ROWS_FULL, BUDGET = range(7)
#: The recorded signals in the order ``cl_signals`` writes them: (instance, variable base name, shape).
SIGNALS = ((TRAJECTORY, "y_d", (2,)), (TRAJECTORY, "y_d_dot", (2,)), (TRAJECTORY, "y_d_ddot", (2,)),
           (CONTROLLER, "tau", (2,)), (CONTROLLER, "e", (2,)), (CONTROLLER, "W_norm", ()),
           (CONTROLLER, "V_norm", ()),
           (PLANT, "theta", (2,)), (PLANT, "theta_dot", (2,)), (PLANT, "delta", (2, 4)), (PLANT, "delta_dot", (2, 4)),
           (PLANT, "d", (2,)), (PLANT, "d_dot", (2,)), (PLANT, "y", (2,)), (PLANT, "y_dot", (2,)),
           (PLANT, "y_tip", (2,)), (PLANT, "tip_x", ()), (PLANT, "tip_y", ()), (PLANT, "deflection_ratio", (2,)),
           (PLANT, "energy", ()))
#: Rows the C loop writes before it hands them to Python.
ROW_CAPACITY = 256
#: Accepted steps per call of the C loop at most (a stop request is seen between calls).
STEPS_PER_CALL = 2000

_double_p = c_compiler.DOUBLE_P
_pair = ctypes.c_double * 2


class LoopSpec(ctypes.Structure):
    """``cl_loop`` of native/closed_loop.h."""

    _fields_ = [("n1", ctypes.c_int), ("n2", ctypes.c_int), ("mass_and_bias", ctypes.c_void_p),
                ("terms", _double_p), ("stiffness", _double_p),
                ("damping", _double_p), ("output", _double_p), ("tip", _double_p), ("tip_slope", _double_p),
                ("length", _pair), ("alpha", ctypes.c_double), ("divergence_ratio", ctypes.c_double),
                ("law", controller_library.LawGains), ("switching", ctypes.c_int), ("gains", _pair),
                ("sliding_omega", ctypes.c_double), ("trajectory", trajectory_library.TrajectoryParameters),
                ("left_limit", ctypes.c_double)]


class ModeSpec(ctypes.Structure):
    """``cl_mode`` of native/closed_loop.h."""

    _fields_ = [("signs", _pair), ("sliding", ctypes.c_int * 2)]


class RunState(ctypes.Structure):
    """``cl_run`` of native/loop_integrator.c."""

    _fields_ = [("t", ctypes.c_double), ("h_abs", ctypes.c_double), ("end", ctypes.c_double),
                ("rtol", ctypes.c_double), ("atol", ctypes.c_double), ("event_resolution", ctypes.c_double),
                ("t_old", ctypes.c_double), ("t_dense", ctypes.c_double), ("started", ctypes.c_int),
                ("peak_samples", ctypes.c_int), ("steps", ctypes.c_long), ("event", ctypes.c_int),
                ("t_trial", ctypes.c_double), ("next_row", ctypes.c_int), ("n_grid", ctypes.c_int),
                ("n_rows", ctypes.c_int), ("capacity", ctypes.c_int), ("pending", ctypes.c_int),
                ("pending_status", ctypes.c_int), ("t_rows", ctypes.c_double),
                ("s", _double_p), ("f", _double_p), ("K", _double_p), ("y_old", _double_p), ("Q", _double_p),
                ("y_stage", _double_p), ("trial", _double_p), ("dense", _double_p), ("grid", _double_p),
                ("row_times", _double_p), ("rows", _double_p), ("peak", _double_p), ("work", _double_p)]


def _declare(lib):
    loop_p, mode_p = ctypes.POINTER(LoopSpec), ctypes.POINTER(ModeSpec)
    for name in ("cl_n_states", "cl_work_size"):
        getattr(lib, name).restype = ctypes.c_int
        getattr(lib, name).argtypes = [loop_p]
    lib.cl_n_signals.restype = ctypes.c_int
    lib.cl_n_signals.argtypes = []
    lib.cl_equivalent.restype = ctypes.c_int
    lib.cl_equivalent.argtypes = [loop_p, ctypes.c_double, _double_p, mode_p, ctypes.c_int] + [_double_p] * 5
    lib.cl_derivative.restype = ctypes.c_int
    lib.cl_derivative.argtypes = [loop_p, ctypes.c_double, _double_p, mode_p, _double_p, _double_p]
    lib.cl_switching_functions.restype = None
    lib.cl_switching_functions.argtypes = [loop_p, ctypes.c_double, _double_p, mode_p, _double_p, _double_p]
    lib.cl_diverged.restype = ctypes.c_int
    lib.cl_diverged.argtypes = [loop_p, _double_p]
    lib.cl_signals.restype = None
    lib.cl_signals.argtypes = [loop_p, ctypes.c_double, _double_p, mode_p, _double_p, _double_p]
    lib.cl_advance.restype = ctypes.c_int
    lib.cl_advance.argtypes = [loop_p, mode_p, ctypes.POINTER(RunState), ctypes.c_int]


#: ``library()``: the loaded ctypes library, or None without a C compiler
library = c_compiler.SharedLibrary(SOURCE_DIR / LIBRARY_NAME, SOURCES, HEADERS, "the closed-loop library", _declare,
                                   INCLUDE_DIRS)


def compiled(loop, sliding_omega: float) -> Optional["CompiledLoop"]:
    """The C twin of `loop` (a `closed_loop.ClosedLoop`), or None without the libraries."""
    lib, plant = library(), plant_library.library()
    if lib is None or plant is None:
        return None
    plant.arm_terms_mass_and_bias.restype = ctypes.c_void_p          # the generated terms of N = (n1, n2)
    plant.arm_terms_mass_and_bias.argtypes = [ctypes.c_int, ctypes.c_int]
    return CompiledLoop(loop, sliding_omega, lib, plant.arm_terms_mass_and_bias(*loop.model.n_modes))


def signal_offsets() -> Dict[Tuple[str, str], Tuple[int, Tuple[int, ...]]]:
    """(instance, base name) -> (position of its first element in the signal vector, shape)."""
    offsets: Dict[Tuple[str, str], Tuple[int, Tuple[int, ...]]] = {}
    position = 0
    for instance, base, shape in SIGNALS:
        offsets[(instance, base)] = (position, shape)
        position += int(np.prod(shape))
    return offsets


class CompiledLoop:
    """The closed loop of a `closed_loop.ClosedLoop` evaluated in C: ``cl_loop`` built from the loop's plain
    plant model, tuning law and trajectory, and the evaluations ClosedLoop delegates to it."""

    def __init__(self, loop, sliding_omega: float, lib, mass_and_bias: int):
        self._lib = lib
        model, n = loop.model, loop.n_q
        tip, tip_slope = np.zeros((2, n)), np.zeros(n)
        starts = (2, 2 + model.n_modes[0])
        for i, (mode, start) in enumerate(zip(model.modes, starts)):    # q = [theta, delta_1, delta_2]
            tip[i, start:start + model.n_modes[i]] = mode.tip
        tip_slope[2:2 + model.n_modes[0]] = model.modes[0].tip_slope
        self._arrays = [np.ascontiguousarray(a, dtype=float) for a in (
            model.terms_parameters, np.diag(model.K), np.diag(model.D), loop.C, tip, tip_slope)]
        self.spec = LoopSpec(*model.n_modes, mass_and_bias, *map(c_compiler.pointer, self._arrays),
                             length=_pair(*model.params.l), alpha=loop.alpha, divergence_ratio=loop.divergence_ratio,
                             law=controller_library.law_gains(loop.law), switching=int(loop.switching),
                             gains=_pair(*(loop.gains if loop.gains is not None else (0.0, 0.0))),
                             sliding_omega=sliding_omega, trajectory=trajectory_library.parameters(loop.trajectory),
                             left_limit=np.inf)
        self._spec_p = ctypes.byref(self.spec)
        self.n_q = n
        self.n_states = lib.cl_n_states(self._spec_p)
        self.n_signals = lib.cl_n_signals()
        if self.n_signals != sum(int(np.prod(shape)) for _, _, shape in SIGNALS):
            raise RuntimeError("the closed-loop library and native_loop.SIGNALS disagree")
        self.work = np.zeros(lib.cl_work_size(self._spec_p))
        self._s = np.zeros(self.n_states)
        self._out = np.zeros(self.n_states)
        self._tau, self._switched = np.zeros(2), np.zeros(2)
        self._signals = np.zeros(self.n_signals)
        ptr = c_compiler.pointer
        self._p = {name: ptr(getattr(self, a)) for name, a in (("s", "_s"), ("out", "_out"), ("tau", "_tau"),
                                                               ("switched", "_switched"), ("signals", "_signals"),
                                                               ("work", "work"))}
        self._modes: Dict[object, ModeSpec] = {}
        self._last_mode: object = None
        self._last_spec = ModeSpec()

    def mode_spec(self, mode) -> ModeSpec:
        """The ``cl_mode`` of a `closed_loop.Mode` (kept: a run meets few distinct modes)."""
        if mode is self._last_mode:
            return self._last_spec
        spec = self._modes.get(mode)
        if spec is None:
            spec = self._modes[mode] = ModeSpec(_pair(*mode.signs), (ctypes.c_int * 2)(*map(int, mode.sliding)))
        self._last_mode, self._last_spec = mode, spec
        return spec

    def set_left_limit(self, left_limit: Optional[float]) -> None:
        self.spec.left_limit = np.inf if left_limit is None else float(left_limit)

    def equivalent(self, t: float, s: np.ndarray, mode, left_limit: Optional[float]):
        """(tau, q_ddot, tau - g, dz) as `ClosedLoop._equivalent`."""
        self.set_left_limit(left_limit)
        self._s[:] = s
        p = self._p
        n = self.n_q
        out = self._out
        if self._lib.cl_equivalent(self._spec_p, t, p["s"], ctypes.byref(self.mode_spec(mode)), 1, p["tau"],
                                   c_compiler.pointer(out[n:2 * n]), p["switched"],
                                   c_compiler.pointer(out[2 * n:]), p["work"]):
            raise np.linalg.LinAlgError("the inertia matrix could not be solved")
        return self._tau.copy(), out[n:2 * n].copy(), self._switched.copy(), out[2 * n:].copy()

    def derivative(self, t: float, s: np.ndarray, mode, left_limit: Optional[float]) -> np.ndarray:
        """ds/dt as `ClosedLoop.derivative` (one C call)."""
        self.set_left_limit(left_limit)
        self._s[:] = s
        p = self._p
        if self._lib.cl_derivative(self._spec_p, t, p["s"], ctypes.byref(self.mode_spec(mode)), p["out"], p["work"]):
            raise np.linalg.LinAlgError("the inertia matrix could not be solved")
        return self._out.copy()

    def switching_functions(self, t: float, s: np.ndarray, mode, left_limit: Optional[float]) -> np.ndarray:
        """As `ClosedLoop.switching_functions`."""
        self.set_left_limit(left_limit)
        self._s[:] = s
        values = np.zeros(2)
        self._lib.cl_switching_functions(self._spec_p, t, self._p["s"], ctypes.byref(self.mode_spec(mode)),
                                         c_compiler.pointer(values), self._p["work"])
        return values

    def diverged(self, s: np.ndarray) -> bool:
        """The C rule of `ClosedLoop.divergence` (True when s has left the sane range)."""
        self._s[:] = s
        return bool(self._lib.cl_diverged(self._spec_p, self._p["s"]))

    def signals(self, t: float, s: np.ndarray, mode) -> np.ndarray:
        """Every recorded signal at (t, s) in the order of `SIGNALS` (`ClosedLoop._signals`)."""
        self._s[:] = s
        self._lib.cl_signals(self._spec_p, t, self._p["s"], ctypes.byref(self.mode_spec(mode)), self._p["signals"],
                             self._p["work"])
        return self._signals.copy()

    def recorder(self, n_columns: int, constants: Dict[int, float],
                 signals: Sequence[Tuple[int, str, str, Tuple[int, ...]]]) -> "CompiledRecorder":
        """The recorder of `ClosedLoop.recorder` on the C signals."""
        offsets = signal_offsets()
        positions = []
        for k, instance, base, index in signals:
            if (instance, base) not in offsets:
                raise ConfigurationError(f"the monolithic engine cannot record {instance}.{base}")
            start, shape = offsets[(instance, base)]
            positions.append(start + (int(np.ravel_multi_index(index, shape)) if shape else 0))
        return CompiledRecorder(self, n_columns, constants, [k for k, *_ in signals], positions)

    def run(self, grid: Sequence[float], rtol: float, atol: float, event_resolution: float, peak: np.ndarray,
            peak_samples: int) -> "CompiledRun":
        """The state of one integration over `grid` (see `CompiledRun`); `peak` is shared with the engine."""
        return CompiledRun(self, grid, rtol, atol, event_resolution, peak, peak_samples)


class CompiledRecorder:
    """Values of the recorded columns, from the C signal vector: at one point (called like the recorder of
    `ClosedLoop.recorder`), or for the rows the C loop wrote (`table`)."""

    def __init__(self, loop: CompiledLoop, n_columns: int, constants: Dict[int, float], columns: List[int],
                 positions: List[int]):
        self._loop = loop
        self._template = np.zeros(n_columns)
        for k, value in constants.items():
            self._template[k] = value
        self._columns, self._positions = np.array(columns, dtype=int), np.array(positions, dtype=int)

    def table(self, signal_rows: np.ndarray) -> List[List[float]]:
        """The column values of each row of signals (rows of the signal vector)."""
        table = np.tile(self._template, (len(signal_rows), 1))
        table[:, self._columns] = signal_rows[:, self._positions]
        return table.tolist()

    def __call__(self, t: float, s: np.ndarray, mode) -> List[float]:
        return self.table(self._loop.signals(t, s, mode)[None, :])[0]


class CompiledRun:
    """The C integration of one run (``cl_advance``): the solver's state carried between calls, the rows it
    writes on `grid` (`rows`, `row_times`, `n_rows`) and the current point (`t`, `s`)."""

    def __init__(self, loop: CompiledLoop, grid: Sequence[float], rtol: float, atol: float,
                 event_resolution: float, peak: np.ndarray, peak_samples: int):
        lib, n = loop._lib, loop.n_states
        self._loop, self._lib = loop, lib
        self.s, self.f, self.trial = np.zeros(n), np.zeros(n), np.zeros(n)
        self._buffers = {"K": np.zeros(7 * n), "y_old": np.zeros(n), "Q": np.zeros(4 * n), "y_stage": np.zeros(n),
                         "dense": np.zeros(n)}
        self.grid = np.ascontiguousarray(grid, dtype=float)
        self.row_times = np.zeros(ROW_CAPACITY)
        self.rows = np.zeros((ROW_CAPACITY, loop.n_signals))
        if peak.dtype != np.float64 or not peak.flags.c_contiguous:
            raise ValueError("peak must be a contiguous float array")
        self.peak = peak
        ptr = c_compiler.pointer
        arrays = {"s": self.s, "f": self.f, "trial": self.trial, "grid": self.grid, "row_times": self.row_times,
                  "rows": self.rows, "peak": peak, "work": loop.work, **self._buffers}
        self.state = RunState(rtol=rtol, atol=atol, event_resolution=event_resolution, peak_samples=peak_samples,
                              n_grid=len(self.grid),
                              capacity=ROW_CAPACITY, **{name: ptr(array) for name, array in arrays.items()})
        self._state_p = ctypes.byref(self.state)

    @property
    def t(self) -> float:
        return self.state.t

    @property
    def steps(self) -> int:
        return self.state.steps

    def start(self, t: float, s: np.ndarray, end: float, next_row: int) -> None:
        """A new solver at (t, s) towards `end`, the rows from grid[next_row] on."""
        state = self.state
        state.t, state.end, state.next_row, state.started = t, end, next_row, 0
        self.s[:] = s

    def advance(self, mode, left_limit: Optional[float]) -> int:
        """Integrate on (see ``cl_advance``); returns its status. The caller empties the rows (`take_rows`)."""
        self._loop.set_left_limit(left_limit)
        return self._lib.cl_advance(self._loop._spec_p, ctypes.byref(self._loop.mode_spec(mode)), self._state_p,
                                    STEPS_PER_CALL)

    def take_rows(self) -> Tuple[np.ndarray, np.ndarray]:
        """(times, signal rows) written since the last call, and the buffer emptied."""
        n = self.state.n_rows
        self.state.n_rows = 0
        return self.row_times[:n], self.rows[:n]
