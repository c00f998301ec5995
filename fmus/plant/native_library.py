"""The plant's compiled hot path: ``native/arm_terms.c`` and ``native/integrator.c`` loaded with ctypes.

The generated inertia terms and the ROS34PW2 step loop exist twice: as C (fast) and as plain Python
(``arm_terms/``, ``integrator.advance``; the same expressions and the same algorithm, about a hundred times
slower). The plant FMU's whole communication step is C too (``native/plant_step.c``, see `native_step`).
The library ``native/libflexarm_plant.so`` is looked up as `fmus.c_compiler.SharedLibrary` describes
(bundled by ``flexarm build`` into the plant FMU, else compiled once into a cache); without it the
Python twins are used.
"""
import ctypes
from pathlib import Path

import numpy as np

from .. import c_compiler

SOURCE_DIR = Path(__file__).resolve().parent / "native"
SOURCES = tuple(SOURCE_DIR / name for name in ("arm_terms.c", "integrator.c", "plant_step.c"))
HEADERS = tuple(SOURCE_DIR / name for name in ("arm_terms.h", "integrator.h"))
LIBRARY_NAME = "libflexarm_plant" + c_compiler.LIBRARY_SUFFIX

_double_p = c_compiler.DOUBLE_P
pointer = c_compiler.pointer


def _declare(lib):
    lib.flexarm_advance.restype = ctypes.c_int
    lib.flexarm_advance.argtypes = [ctypes.c_int, ctypes.c_int, _double_p, _double_p, ctypes.c_double, _double_p,
                                    ctypes.c_double, ctypes.c_double, _double_p, _double_p, _double_p]
    lib.flexarm_mass_and_bias.restype = ctypes.c_int
    lib.flexarm_mass_and_bias.argtypes = [ctypes.c_int, ctypes.c_int] + [_double_p] * 5


#: ``library()``: the loaded ctypes library, or None when only the Python twins are available
library = c_compiler.SharedLibrary(SOURCE_DIR / LIBRARY_NAME, SOURCES, HEADERS, "the plant library", _declare)
compile_library = library.compile
cached_library = library.cached


def as_c_array(values):
    """A C-contiguous float64 copy of ``values``."""
    return np.ascontiguousarray(values, dtype=np.float64)
