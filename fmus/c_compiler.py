"""The system C compiler, for the parts of the FMUs compiled from C (the loader, the plant's library).

Standard library only: the builder and the FMU sources both use it.
"""
import os
import shutil
from typing import Optional

#: Compiler commands tried in order when $CC is not set.
COMPILERS = ("cc", "gcc", "clang")


def find_c_compiler() -> Optional[str]:
    """$CC, else the first of `COMPILERS` on the PATH, else None."""
    return os.environ.get("CC") or next(filter(None, map(shutil.which, COMPILERS)), None)
