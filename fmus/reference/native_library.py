"""The trajectory's compiled twin: ``native/trajectory.c`` loaded with ctypes.

The trajectory exists twice: as C and as plain Python (`trajectory.Trajectory`, the same expressions).
The library ``native/libflexarm_trajectory.so`` holds the evaluation and the TipTrajectory FMU's step and
outputs (``native/trajectory_step.c``, see `native_step`); it is looked up as `fmus.c_compiler.SharedLibrary`
describes (bundled by ``flexarm build`` into the trajectory FMU, else compiled once into a cache); without
it the Python twin is used. The monolithic engine compiles ``native/trajectory.c`` into its own loop.
"""
import ctypes
from pathlib import Path
from typing import Tuple

import numpy as np

from .. import c_compiler
from .trajectory import Trajectory

SOURCE_DIR = Path(__file__).resolve().parent / "native"
SOURCES = (SOURCE_DIR / "trajectory.c", SOURCE_DIR / "trajectory_step.c")
HEADERS = (SOURCE_DIR / "trajectory.h",)
LIBRARY_NAME = "libflexarm_trajectory" + c_compiler.LIBRARY_SUFFIX
N_JOINTS = 2

_pair = ctypes.c_double * N_JOINTS


class TrajectoryParameters(ctypes.Structure):
    """``flexarm_trajectory`` of native/trajectory.h."""

    _fields_ = [("profile", ctypes.c_int), ("t_switch", ctypes.c_double), ("amplitude", _pair),
                ("frequency", _pair), ("phase", _pair)]


def parameters(trajectory: Trajectory) -> TrajectoryParameters:
    """The `TrajectoryParameters` of `trajectory`."""
    return TrajectoryParameters(profile=trajectory.profile, t_switch=trajectory.t_switch,
                                amplitude=_pair(*trajectory.amplitude), frequency=_pair(*trajectory.frequency),
                                phase=_pair(*trajectory.phase))


def _declare(lib: ctypes.CDLL) -> None:
    lib.flexarm_trajectory_evaluate.restype = None
    lib.flexarm_trajectory_evaluate.argtypes = [ctypes.POINTER(TrajectoryParameters), ctypes.c_double,
                                                c_compiler.DOUBLE_P]


#: ``library()``: the loaded ctypes library, or None when only the Python twin is available
library = c_compiler.SharedLibrary(SOURCE_DIR / LIBRARY_NAME, SOURCES, HEADERS, "the trajectory library", _declare)
cached_library = library.cached


def evaluate(trajectory: Trajectory, t: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y_d, y_d_dot, y_d_ddot) of `trajectory` at time t evaluated in C, as `Trajectory.evaluate` gives
    them; RuntimeError without the library."""
    lib = library()
    if lib is None:
        raise RuntimeError("the trajectory library is not available")
    desired = np.zeros(3 * N_JOINTS)
    lib.flexarm_trajectory_evaluate(ctypes.byref(parameters(trajectory)), float(t), c_compiler.pointer(desired))
    return desired[:2], desired[2:4], desired[4:]
