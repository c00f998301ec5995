"""The controllers' compiled hot path: ``native/nn_laws.c`` loaded with ctypes.

The network, both tuning laws, the rate bound and the RK4 substep loop exist twice: as C (fast) and as
plain Python (``laws``, ``integrator.integrate_weights``; the same equations and the same substep rule).
The library ``native/libflexarm_controller.so`` is looked up as `fmus.c_compiler.SharedLibrary` describes
(bundled by ``flexarm build`` into the controller FMUs, else compiled once into a cache); without it the
Python twins are used. `compiled` gives a law's C evaluation, with the methods of the law it mirrors.
The controller FMUs' whole communication step is C too (``native/controller_step.c``, see `native_step`).
"""
import ctypes
from pathlib import Path

import numpy as np

from .. import c_compiler
from .integrator import DEFAULT_MAX_SUBSTEP, MAX_SUBSTEPS, RATE_STEP_PRODUCT
from .laws import LewisLaw, ProposedLaw
from .nn import N_JOINTS

SOURCE_DIR = Path(__file__).resolve().parent / "native"
SOURCES = (SOURCE_DIR / "nn_laws.c", SOURCE_DIR / "controller_step.c")
HEADERS = (SOURCE_DIR / "nn_laws.h",)
LIBRARY_NAME = "libflexarm_controller" + c_compiler.LIBRARY_SUFFIX
NN_PROPOSED, NN_LEWIS = 0, 1
N_CONTROLLER_INPUTS = 5 * N_JOINTS

_double_p = c_compiler.DOUBLE_P
_pair = ctypes.c_double * N_JOINTS


class LawGains(ctypes.Structure):
    """``nn_law`` of native/nn_laws.h: the gains of one tuning law."""

    _fields_ = [("kind", ctypes.c_int), ("h", ctypes.c_int), ("gamma_w", ctypes.c_double),
                ("gamma_v", ctypes.c_double), ("tau_max", ctypes.c_double), ("kp", _pair), ("phi", ctypes.c_double),
                ("kv", _pair), ("lambda_", _pair), ("kappa", ctypes.c_double), ("kz", ctypes.c_double),
                ("zm", ctypes.c_double)]


def law_gains(law):
    """The `LawGains` of a `ProposedLaw` or `LewisLaw`."""
    gains = LawGains(h=law.h, gamma_w=law.gamma_w, gamma_v=law.gamma_v, tau_max=law.tau_max)
    if isinstance(law, ProposedLaw):
        gains.kind, gains.kp, gains.phi = NN_PROPOSED, _pair(*law.Kp), law.phi
    elif isinstance(law, LewisLaw):
        gains.kind, gains.kv, gains.lambda_ = NN_LEWIS, _pair(*law.Kv), _pair(*law.Lambda)
        gains.kappa, gains.kz, gains.zm = law.kappa, law.Kz, law.Zm
    else:
        raise TypeError(f"no C twin for {type(law).__name__}")
    return gains


def _declare(lib):
    law_p = ctypes.POINTER(LawGains)
    lib.nn_work_size.restype = ctypes.c_int
    lib.nn_work_size.argtypes = [ctypes.c_int]
    lib.nn_torque_and_derivative.restype = None
    lib.nn_torque_and_derivative.argtypes = [law_p, _double_p, _double_p, _double_p, _double_p, _double_p]
    lib.nn_rate_bound.restype = ctypes.c_double
    lib.nn_rate_bound.argtypes = [law_p, _double_p, _double_p, _double_p]
    lib.nn_integrate_weights.restype = ctypes.c_int
    lib.nn_integrate_weights.argtypes = [law_p, _double_p, ctypes.c_double, _double_p, ctypes.c_double,
                                         ctypes.c_double, ctypes.c_double, _double_p, _double_p]


#: ``library()``: the loaded ctypes library, or None when only the Python twins are available
library = c_compiler.SharedLibrary(SOURCE_DIR / LIBRARY_NAME, SOURCES, HEADERS, "the controller library", _declare)
cached_library = library.cached


def compiled(law):
    """The C evaluation of `law` (a `CompiledLaw`), or None without the library."""
    lib = library()
    return None if lib is None else CompiledLaw(law, lib)


class CompiledLaw:
    """A tuning law evaluated by the C library: the methods of `laws.NNTuningLaw` used on the hot path,
    with the same arguments, and the step integration of `integrator.integrate_weights`.

    The arrays handed to C are owned here, so their pointers are converted once.
    """

    def __init__(self, law, lib):
        self.law = law
        self._lib = lib
        self.gains = law_gains(law)
        self._gains_p = ctypes.byref(self.gains)
        self._inputs = np.zeros(N_CONTROLLER_INPUTS)
        self._z = np.zeros(law.n_states)
        self._z_out = np.zeros(law.n_states)
        self._tau = np.zeros(N_JOINTS)
        self._dz = np.zeros(law.n_states)
        self._work = np.zeros(lib.nn_work_size(law.h))
        ptr = c_compiler.pointer
        self._p = [ptr(a) for a in (self._z, self._inputs, self._tau, self._dz, self._z_out, self._work)]

    def _load(self, z, e, e_dot, y_d, y_d_dot, y_d_ddot):
        self._z[:] = z
        inputs = self._inputs
        inputs[0:2], inputs[2:4], inputs[4:6], inputs[6:8], inputs[8:10] = e, e_dot, y_d, y_d_dot, y_d_ddot

    def torque_and_derivative(self, z, e, e_dot, y_d, y_d_dot, y_d_ddot, torque=True, derivative=True):
        """(tau, dz/dt) as `laws.NNTuningLaw.torque_and_derivative` (both are always evaluated)."""
        self._load(z, e, e_dot, y_d, y_d_dot, y_d_ddot)
        pz, pin, ptau, pdz, _, pwork = self._p
        self._lib.nn_torque_and_derivative(self._gains_p, pz, pin, ptau, pdz, pwork)
        return (self._tau.copy() if torque else None), (self._dz.copy() if derivative else None)

    def torque(self, z, e, e_dot, y_d, y_d_dot, y_d_ddot):
        """Control torque tau (N.m, shape (2,)) for weights z and the current inputs."""
        self._load(z, e, e_dot, y_d, y_d_dot, y_d_ddot)
        pz, pin, ptau, _, _, pwork = self._p
        self._lib.nn_torque_and_derivative(self._gains_p, pz, pin, ptau, None, pwork)
        return self._tau.copy()

    def rate_bound(self, z, e, e_dot, y_d, y_d_dot, y_d_ddot):
        """Upper bound (1/s) of the spectral radius of the weight ODE's Jacobian (`laws`)."""
        self._load(z, e, e_dot, y_d, y_d_dot, y_d_ddot)
        pz, pin, _, _, _, pwork = self._p
        return self._lib.nn_rate_bound(self._gains_p, pz, pin, pwork)

    def integrate(self, z, h, inputs, max_substep=DEFAULT_MAX_SUBSTEP):
        """`integrator.integrate_weights` in C: the weights after a step h from z with ``inputs`` held, or
        None when they diverge."""
        self._load(z, *inputs)
        pz, pin, _, _, pz_out, pwork = self._p
        status = self._lib.nn_integrate_weights(self._gains_p, pz, float(h), pin, float(max_substep),
                                                RATE_STEP_PRODUCT, float(MAX_SUBSTEPS), pz_out, pwork)
        return self._z_out.copy() if status == 0 else None
