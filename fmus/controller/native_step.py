"""The controller FMUs' communication step and direct-feedthrough outputs in C (``native/controller_step.c``)
on the slave's buffer, with ctypes.

`ControllerStep` fills the C context (`ControllerContext`, the struct ``nn_controller``: same fields,
same order) for one law and one weight vector: the gains by value (`native_library.law_gains`), the
substep rule of :mod:`.integrator`, the addresses of the inputs and outputs in the slave's buffer and
of the weights. The slave takes its steps with `ControllerStep.step` and `ControllerStep.commit` and
reads its torque after `ControllerStep.refresh`; the FMU's loader calls the functions of
`ControllerStep.native_functions` (see ``fmus/base/fast_path.py``): both run the same C.
"""
import ctypes
from typing import Optional, Protocol, Tuple

import numpy as np

from .. import c_compiler
from ..base.fast_path import NativeFunction, declare_native_step, native_functions
from ..base.storage import RealStorage
from . import native_library
from .integrator import MAX_SUBSTEPS, RATE_STEP_PRODUCT
from .laws import NNTuningLaw


class ControllerSettings(Protocol):
    """What the C step takes from a controller slave (`slave._NNControllerSlave`): its buffer and settings."""
    _storage: RealStorage
    max_substep: float


#: Result of `ControllerStep.step` (nn_laws.h: NN_OK, NN_DIVERGED).
OK, DIVERGED = 0, 1
#: The controller's inputs and outputs, in the order of `ControllerContext`.
INPUTS = ("y", "y_dot", "y_d", "y_d_dot", "y_d_ddot")
OUTPUTS = ("tau", "e", "W_norm", "V_norm")
#: The outputs `refresh` computes when they are read (the direct feedthrough).
COMPUTED = ("tau", "e")

_double_p = c_compiler.DOUBLE_P


class ControllerContext(ctypes.Structure):
    """``nn_controller`` of ``native/controller_step.c``."""

    _fields_ = [
        ("law", native_library.LawGains),
        ("max_substep", ctypes.c_double), ("rate_step_product", ctypes.c_double), ("max_substeps", ctypes.c_double),
        *((name, _double_p) for name in INPUTS),
        ("z", _double_p), ("z_new", _double_p), ("work", _double_p),
        *((name, _double_p) for name in OUTPUTS),
    ]


#: The prefix of the C functions (see `fast_path.declare_native_step`).
PREFIX = "nn_controller"


class ControllerStep:
    """The C step and outputs of `slave` for `law` and the weight vector `weights` (kept in place: the
    C writes the stepped weights into it)."""

    def __init__(self, lib: ctypes.CDLL, slave: ControllerSettings, law: NNTuningLaw,
                 weights: np.ndarray) -> None:
        declare_native_step(lib, PREFIX, ControllerContext)
        self._lib = lib
        self.weights = weights
        self._z_new, self._work = np.zeros(law.n_states), np.zeros(lib.nn_work_size(law.h))
        storage = slave._storage
        c = self.context = ControllerContext(law=native_library.law_gains(law), max_substep=slave.max_substep,
                                             rate_step_product=RATE_STEP_PRODUCT, max_substeps=float(MAX_SUBSTEPS))
        for name in (*INPUTS, *OUTPUTS):
            setattr(c, name, ctypes.cast(storage.address(name), _double_p))
        c.z, c.z_new, c.work = (c_compiler.pointer(a) for a in (weights, self._z_new, self._work))
        self._pointer = ctypes.byref(c)

    @classmethod
    def create(cls, slave: ControllerSettings, law: NNTuningLaw,
               weights: np.ndarray) -> Optional["ControllerStep"]:
        """The C step, or None without the controller's library (the slave then steps in Python)."""
        lib = native_library.library()
        return None if lib is None else cls(lib, slave, law, weights)

    def step(self, h: float) -> int:
        """Take the step from the weights (nothing changes yet): OK or DIVERGED."""
        return self._lib.nn_controller_step(self._pointer, h)

    def commit(self) -> None:
        """The weights after the last `step` become the weights, their norms the outputs."""
        self._lib.nn_controller_commit(self._pointer)

    def publish(self) -> None:
        """The norm outputs of the current weights."""
        self._lib.nn_controller_publish(self._pointer)

    def refresh(self) -> None:
        """The torque and error outputs of the inputs as set and the current weights."""
        self._lib.nn_controller_refresh(self._pointer)

    def native_functions(self) -> Tuple[NativeFunction, NativeFunction]:
        """The loader's step and refresh functions with this context (`FlexarmSlave.use_native`)."""
        return native_functions(self._lib, PREFIX, self.context)
