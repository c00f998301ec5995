"""The plant FMU's communication step in C (``native/plant_step.c``) on the slave's buffer, with ctypes.

`PlantStep` fills the C context (`PlantContext`, the struct ``flexarm_plant``: same fields, same
order) for one model and integrator: the parameters by value, the addresses of the state, the
control vector, the torque input and the outputs in the slave's buffer. The slave takes its steps
with `PlantStep.step` and `PlantStep.commit`; the FMU's loader takes them with the function of
`PlantStep.native_step` (see ``fmus/base/fast_path.py``), both running the same C.
"""
import ctypes
from typing import Optional, Protocol, Tuple

import numpy as np

from ..base.fast_path import NativeFunction, declare_native_step, native_functions
from ..base.storage import RealStorage
from . import native_library
from .arm_model import MAX_MODES, ArmModel
from .integrator import failure_message


class PlantSettings(Protocol):
    """What the C step takes from the plant slave (`slave.FlexibleArm`): its buffer and settings."""
    _storage: RealStorage
    alpha: float
    rtol: float
    atol: float
    divergence_ratio: float
    deflection_ratio_limit: float

#: Results of `PlantStep.step` beyond the integrator's (integrator.OK, STEP_UNDERFLOW, NOT_FINITE).
DIVERGED, STATE_NOT_FINITE, PASSES_LIMIT = 4, 5, 6
#: The plant's outputs the C step writes, in the order of `PlantContext`.
OUTPUTS = ("theta", "theta_dot", "delta", "delta_dot", "d", "y", "y_dot", "y_tip", "tip_x", "tip_y",
           "deflection_ratio", "energy")
MAX_X = 2 * (2 + 2 * MAX_MODES)

_double_p = ctypes.POINTER(ctypes.c_double)


class PlantContext(ctypes.Structure):
    """``flexarm_plant`` of ``native/plant_step.c``."""

    _fields_ = [
        ("n1", ctypes.c_int), ("n2", ctypes.c_int),
        ("alpha", ctypes.c_double), ("rtol", ctypes.c_double), ("atol", ctypes.c_double),
        ("divergence_ratio", ctypes.c_double), ("deflection_ratio_limit", ctypes.c_double),
        ("warned", ctypes.c_int), ("energy_current", ctypes.c_int),
        ("x", _double_p), ("control", _double_p), ("tau", _double_p),
        ("k", _double_p), ("dmp", _double_p), ("p", _double_p),
        ("tip", (ctypes.c_double * MAX_MODES) * 2), ("slope", ctypes.c_double * MAX_MODES),
        ("length", ctypes.c_double * 2),
        *((name, _double_p) for name in OUTPUTS),
        ("x_new", ctypes.c_double * MAX_X), ("control_new", ctypes.c_double * 4), ("ratio_new", ctypes.c_double * 2),
    ]


#: The prefix of the C functions (see `fast_path.declare_native_step`).
PREFIX = "flexarm_plant"


class PlantStep:
    """The C step of `slave` for its current model and integrator (built by `create`)."""

    def __init__(self, lib: ctypes.CDLL, slave: PlantSettings, model: ArmModel) -> None:
        declare_native_step(lib, PREFIX, PlantContext)
        self._lib = lib
        storage = slave._storage
        c = self.context = PlantContext()
        c.n1, c.n2 = model.n_modes
        c.alpha, c.rtol, c.atol = slave.alpha, slave.rtol, slave.atol
        c.divergence_ratio, c.deflection_ratio_limit = slave.divergence_ratio, slave.deflection_ratio_limit
        # the arrays the C reads, converted as the integrator converts them
        self._arrays = (np.ascontiguousarray(np.diag(model.K)), np.ascontiguousarray(np.diag(model.D)),
                        native_library.as_c_array(model.terms_parameters))
        c.k, c.dmp, c.p = (native_library.pointer(a) for a in self._arrays)
        c.x = ctypes.cast(storage.address("x_all"), _double_p)
        c.control = ctypes.cast(storage.address("control"), _double_p)
        c.tau = ctypes.cast(storage.address("tau"), _double_p)
        for name in OUTPUTS:
            setattr(c, name, ctypes.cast(storage.address(name), _double_p))
        for i, mode in enumerate(model.modes):
            for j, value in enumerate(mode.tip):
                c.tip[i][j] = value
        for j, value in enumerate(model.modes[0].tip_slope):
            c.slope[j] = value
        c.length[0], c.length[1] = model.params.l

    @classmethod
    def create(cls, slave: PlantSettings, model: ArmModel) -> Optional["PlantStep"]:
        """The C step, or None without the plant's library (the slave then steps in Python)."""
        lib = native_library.library()
        return None if lib is None else cls(lib, slave, model)

    def step(self, h: float) -> int:
        """Take the step from the state (nothing changes yet): OK, PASSES_LIMIT or a failure."""
        return self._lib.flexarm_plant_step(ctypes.byref(self.context), h)

    def commit(self) -> None:
        """The state after the last `step` becomes the state, its outputs the outputs."""
        self._lib.flexarm_plant_commit(ctypes.byref(self.context))

    def publish(self) -> None:
        """The outputs of the current state."""
        self._lib.flexarm_plant_publish(ctypes.byref(self.context))

    def refresh(self) -> None:
        """The energy output of the current state."""
        self._lib.flexarm_plant_refresh(ctypes.byref(self.context))

    def resync(self, warned: bool) -> None:
        """After the buffer changed outside the C step (a restored state, a warning given): the energy is
        out of date, `warned` is what the slave knows."""
        self.context.energy_current, self.context.warned = 0, int(warned)

    def failure(self, status: int) -> str:
        """Why the last `step` failed (status STEP_UNDERFLOW or NOT_FINITE), as the integrator says it."""
        return failure_message(status, np.ctypeslib.as_array(self.context.control_new))

    @property
    def ratio_new(self) -> np.ndarray:
        """|d_i| / l_i of the last `step`'s state."""
        return np.ctypeslib.as_array(self.context.ratio_new).copy()

    def native_functions(self) -> Tuple[NativeFunction, NativeFunction]:
        """The loader's step and refresh functions with this context (`FlexarmSlave.use_native`)."""
        return native_functions(self._lib, PREFIX, self.context)

    def restored_function(self) -> NativeFunction:
        """The function the loader calls after it restored a state, with this context (`FlexarmSlave.use_native`)."""
        address = ctypes.cast(self._lib.flexarm_plant_restored, ctypes.c_void_p).value
        assert address is not None
        return address, ctypes.addressof(self.context)
