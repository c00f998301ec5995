"""The TipTrajectory FMU's step and outputs in C (``native/trajectory_step.c``) on the slave's buffer, with
ctypes.

`TrajectoryOutputs` fills the C context (`TrajectoryContext`, the struct ``trajectory_outputs``: same
fields, same order): the trajectory's parameters by value, the address of the slave's time and those of
its outputs in the slave's buffer. The slave brings its outputs up to date with `TrajectoryOutputs.refresh`;
the FMU's loader calls the functions of `TrajectoryOutputs.native_functions` (see ``fmus/base/fast_path.py``):
both run the same C.
"""
import ctypes
from typing import Optional, Protocol, Tuple

from .. import c_compiler
from ..base.fast_path import NativeFunction, native_functions
from ..base.storage import RealStorage
from . import native_library
from .trajectory import Trajectory

#: The trajectory's outputs, in the order of `TrajectoryContext`; all computed by `refresh` when read.
OUTPUTS = ("y_d", "y_d_dot", "y_d_ddot")
#: The prefix of the C functions (see `fast_path.native_functions`).
PREFIX = "flexarm_trajectory"

_double_p = c_compiler.DOUBLE_P


class TrajectorySettings(Protocol):
    """What the C outputs take from the trajectory slave (`slave.TipTrajectory`): its buffer and the
    address of its time."""
    _storage: RealStorage

    @property
    def time_address(self) -> int: ...


class TrajectoryContext(ctypes.Structure):
    """``trajectory_outputs`` of ``native/trajectory_step.c``."""

    _fields_ = [("trajectory", native_library.TrajectoryParameters), ("time", _double_p),
                *((name, _double_p) for name in OUTPUTS)]


class TrajectoryOutputs:
    """The C outputs of `slave` for `trajectory` (built by `create`)."""

    def __init__(self, lib: ctypes.CDLL, slave: TrajectorySettings, trajectory: Trajectory) -> None:
        lib.flexarm_trajectory_refresh.restype = ctypes.c_int
        lib.flexarm_trajectory_refresh.argtypes = [ctypes.POINTER(TrajectoryContext)]
        self._lib = lib
        c = self.context = TrajectoryContext(trajectory=native_library.parameters(trajectory),
                                             time=ctypes.cast(slave.time_address, _double_p))
        for name in OUTPUTS:
            setattr(c, name, ctypes.cast(slave._storage.address(name), _double_p))
        self._pointer = ctypes.byref(c)

    @classmethod
    def create(cls, slave: TrajectorySettings, trajectory: Trajectory) -> Optional["TrajectoryOutputs"]:
        """The C outputs, or None without the trajectory's library (the slave then computes them in Python)."""
        lib = native_library.library()
        return None if lib is None else cls(lib, slave, trajectory)

    def refresh(self) -> None:
        """The outputs at the slave's current time."""
        self._lib.flexarm_trajectory_refresh(self._pointer)

    def native_functions(self) -> Tuple[NativeFunction, NativeFunction]:
        """The loader's step and refresh functions with this context (`FlexarmSlave.use_native`)."""
        return native_functions(self._lib, PREFIX, self.context)
