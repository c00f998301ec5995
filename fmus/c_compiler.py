"""The system C compiler, and the shared libraries compiled with it for the hot paths written in C
(the plant's and the controllers' libraries, the monolithic engine's loop; the loader has its own build).

A `SharedLibrary` is looked up, in order:

1. the copy bundled next to its sources (``flexarm build`` compiles the FMUs' libraries into them);
2. a copy compiled on first use with the system C compiler (``$CC``, else the first of `COMPILERS` on the
   PATH) into a cache directory, ``$FLEXARM_CACHE_DIR``, else ``~/.cache/flexarm-cosim`` or, if that is
   not writable, one in the temporary directory, keyed by a hash of the sources and headers;
3. none (no compiler, or ``FLEXARM_NO_NATIVE=1``): the caller then uses its plain-Python twin.

Standard library only: the builder, the FMU sources and the engines all use it.
"""
import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable, Optional, Sequence

#: Compiler commands tried in order when $CC is not set.
COMPILERS = ("cc", "gcc", "clang")
LIBRARY_SUFFIX = ".dll" if sys.platform == "win32" else ".dylib" if sys.platform == "darwin" else ".so"
#: ctypes type of a pointer to doubles, the argument type of every array the libraries take.
DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def find_c_compiler() -> Optional[str]:
    """$CC, else the first of `COMPILERS` on the PATH, else None."""
    return os.environ.get("CC") or next(filter(None, map(shutil.which, COMPILERS)), None)


def files_hash(files: Sequence[Path]) -> str:
    """Hash of the contents of `files`, in order (names a cached library)."""
    digest = hashlib.sha256()
    for path in files:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def compile_library(target: Path, sources: Sequence[Path], what: str,
                    include_dirs: Sequence[Path] = ()) -> Optional[Path]:
    """Compile `sources` into the shared library `target`; return target, or None without a compiler.

    Raises RuntimeError (naming `what`) when the compiler fails.
    """
    compiler = find_c_compiler()
    if compiler is None:
        return None
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as work:
        partial = Path(work) / target.name
        # no fused multiply-adds: the C then rounds as its Python twins do (numpy never fuses)
        command = [compiler, "-O2", "-ffp-contract=off", "-shared", "-fPIC", *(f"-I{d}" for d in include_dirs),
                   "-o", str(partial),
                   *map(str, sources), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"compiling {what} failed: {' '.join(command)}\n{result.stderr}")
        os.replace(partial, target)   # atomic: concurrent first uses never load a half-written file
    return target


def _cache_dirs():
    if os.environ.get("FLEXARM_CACHE_DIR"):
        return [Path(os.environ["FLEXARM_CACHE_DIR"])]
    user = os.getuid() if hasattr(os, "getuid") else 0
    return [Path.home() / ".cache" / "flexarm-cosim", Path(tempfile.gettempdir()) / f"flexarm-cosim-{user}"]


def cached_library(name: str, sources: Sequence[Path], headers: Sequence[Path], what: str,
                   include_dirs: Sequence[Path] = ()) -> Optional[Path]:
    """Path of library `name` compiled from the current `sources` (compiling it once if needed), or None."""
    key = files_hash([*sources, *headers])
    for cache in _cache_dirs():
        cached = cache / key / name
        if cached.exists():
            return cached
        try:
            return compile_library(cached, sources, what, include_dirs)
        except OSError:
            continue            # not writable: try the next place
        except RuntimeError:
            return None
    return None


class SharedLibrary:
    """One library of the project: where it is bundled, what it is compiled from, and, once looked up
    (on the first call, see the module docstring), the loaded library with its functions declared."""

    def __init__(self, bundled: Path, sources: Sequence[Path], headers: Sequence[Path], what: str,
                 declare: Callable[[ctypes.CDLL], None], include_dirs: Sequence[Path] = ()):
        self.bundled, self.sources, self.headers, self.what = Path(bundled), tuple(sources), tuple(headers), what
        self.include_dirs, self._declare = tuple(include_dirs), declare
        self._library: Optional[ctypes.CDLL] = None
        self._looked_up = False

    def compile(self, target: Path) -> Optional[Path]:
        """Compile the library to `target`; return target, or None without a compiler."""
        return compile_library(target, self.sources, self.what, self.include_dirs)

    def cached(self) -> Optional[Path]:
        """Path of the library compiled from the current sources (compiling it once if needed), or None."""
        return cached_library(self.bundled.name, self.sources, self.headers, self.what, self.include_dirs)

    def __call__(self) -> Optional[ctypes.CDLL]:
        """The loaded library, or None when only the Python twins are available."""
        if not self._looked_up:
            self._looked_up = True
            path = None if os.environ.get("FLEXARM_NO_NATIVE") else \
                self.bundled if self.bundled.exists() else self.cached()
            if path is not None:
                library = ctypes.CDLL(str(path))
                self._declare(library)
                self._library = library
        return self._library


def pointer(array) -> "ctypes._Pointer":
    """ctypes pointer to the data of a C-contiguous float64 numpy array."""
    return array.ctypes.data_as(DOUBLE_P)
