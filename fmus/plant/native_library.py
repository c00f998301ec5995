"""The plant's compiled hot path: ``native/arm_terms.c`` and ``native/integrator.c`` loaded with ctypes.

The generated inertia terms and the ROS34PW2 step loop exist twice: as C (fast) and as plain Python
(``arm_terms/``, ``integrator.advance``; the same expressions and the same algorithm, about a hundred times
slower). The library is looked up, in order:

1. ``native/libflexarm_plant.so`` next to the sources (``flexarm build`` compiles it into every FMU);
2. a copy compiled on first use with the system C compiler (``$CC``, else the first of cc, gcc, clang:
   `fmus.c_compiler`) into a cache directory, ``$FLEXARM_CACHE_DIR``, else ``~/.cache/flexarm-cosim``
   or, if that is not writable, one in the temporary directory, keyed by a hash of the sources;
3. none (no compiler, or ``FLEXARM_NO_NATIVE=1``): the Python twins are used.
"""
import ctypes
import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
from numpy.typing import ArrayLike

from ..c_compiler import find_c_compiler

SOURCE_DIR = Path(__file__).resolve().parent / "native"
SOURCES = ("arm_terms.c", "integrator.c")
LIBRARY_NAME = "libflexarm_plant" + (".dll" if sys.platform == "win32" else ".dylib" if sys.platform == "darwin" else ".so")

_double_p = ctypes.POINTER(ctypes.c_double)
_library: Optional[ctypes.CDLL] = None
_looked_up = False


def source_hash() -> str:
    """Hash of the C sources and header, naming the cached library."""
    digest = hashlib.sha256()
    for name in (*SOURCES, "arm_terms.h"):
        digest.update((SOURCE_DIR / name).read_bytes())
    return digest.hexdigest()[:16]


def compile_library(target: Union[str, Path]) -> Optional[Path]:
    """Compile the library to ``target`` with the system C compiler; return target, or None without one."""
    compiler = find_c_compiler()
    if compiler is None:
        return None
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as work:
        partial = Path(work) / target.name
        command = [compiler, "-O2", "-shared", "-fPIC", "-o", str(partial),
                   *(str(SOURCE_DIR / s) for s in SOURCES), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"compiling the plant library failed: {' '.join(command)}\n{result.stderr}")
        os.replace(partial, target)   # atomic: concurrent first uses never load a half-written file
    return target


def cached_library() -> Optional[Path]:
    """Path of the library compiled from the current sources (compiling it once if needed), or None."""
    home_cache = Path.home() / ".cache" / "flexarm-cosim"
    caches = [Path(os.environ["FLEXARM_CACHE_DIR"])] if os.environ.get("FLEXARM_CACHE_DIR") else \
        [home_cache, Path(tempfile.gettempdir()) / f"flexarm-cosim-{os.getuid() if hasattr(os, 'getuid') else 0}"]
    for cache in caches:
        cached = cache / source_hash() / LIBRARY_NAME
        if cached.exists():
            return cached
        try:
            return compile_library(cached)
        except OSError:
            continue            # not writable: try the next place
        except RuntimeError:
            return None
    return None


def library() -> Optional[ctypes.CDLL]:
    """The loaded ctypes library, or None when only the Python twins are available."""
    global _library, _looked_up
    if not _looked_up:
        _looked_up = True
        bundled = SOURCE_DIR / LIBRARY_NAME
        path = None if os.environ.get("FLEXARM_NO_NATIVE") else bundled if bundled.exists() else cached_library()
        if path is not None:
            lib = ctypes.CDLL(str(path))
            lib.flexarm_advance.restype = ctypes.c_int
            lib.flexarm_advance.argtypes = [ctypes.c_int, ctypes.c_int, _double_p, _double_p, ctypes.c_double,
                                            _double_p, ctypes.c_double, ctypes.c_double, _double_p, _double_p,
                                            _double_p]
            lib.flexarm_mass_and_bias.restype = ctypes.c_int
            lib.flexarm_mass_and_bias.argtypes = [ctypes.c_int, ctypes.c_int] + [_double_p] * 5
            _library = lib
    return _library


def pointer(array: np.ndarray) -> Any:
    """ctypes pointer to the data of a C-contiguous float64 array."""
    return array.ctypes.data_as(_double_p)


def as_c_array(values: ArrayLike) -> np.ndarray:
    """A C-contiguous float64 copy of ``values``."""
    return np.ascontiguousarray(values, dtype=np.float64)
