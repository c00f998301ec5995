"""The fast path: the FMU's loader serves fmi2GetReal, fmi2SetReal and fmi2DoStep without Python.

Every slave owns a `SharedBlock` (the C struct ``flexarm_shared`` of ``fmus/loader/flexarm_loader.c``,
whose header comment is the contract) and, inside an FMU, hands its address to the FMU's loader
while pythonfmu's binary constructs it (`FastPath.attach`). The block holds the slave's time, whether
it is in Step Mode, and, from its first entry into Step Mode on, one row per value reference: the
address of the Real value in the slave's buffer (:mod:`.storage`), its role (read, input, computed
by a native function, or not served) and the bounds a set value must lie in. A slave with a step in
C also names it there (`FastPath.use_native`): a function ``int step(void *context, double h)``
that takes a whole communication step when it returns 0 and changes nothing otherwise, and
``int refresh(void *context)``, which brings the computed outputs up to date.

While the slave is in Step Mode the loader then answers, without calling Python, an fmi2SetReal of
inputs whose values are all finite and inside their bounds, an fmi2GetReal of served variables and
an fmi2DoStep with a legal step whose native step returns 0. Any other call, and any call with a
value Python would refuse, goes to Python as before, which checks, logs and answers it: the rules
(and the messages) of every call stay Python's, and what the loader writes is what Python reads,
since it writes into the slave's own buffer. ``FLEXARM_NO_FAST_PATH=1`` (read when a slave is
constructed) keeps every call on the Python path.

FMU states: whenever the slave makes a snapshot (:mod:`.fmu_state`), `FastPath.describe_snapshot`
writes into the block its parts that change without Python: the time, the whole Real buffer and the
internal arrays the native step changes in place (named with `FastPath.use_native`), each with its
address, length and offset in the snapshot. The loader then keeps the states of a slave with a native
step in C, as copies of one Python snapshot per generation with the parts copied in, and restores
them by copying the parts back, calling the native ``restored(context)`` for what Python's restore
does to the native context (the loader's header comment is the contract).
"""
import ctypes
import math
import os
from pathlib import Path
from typing import Collection, Mapping, Optional, Sequence, Tuple, Type

import numpy as np

from .fmu_state import StateLayout
from .lifecycle import TIME_ATOL, TIME_RTOL
from .storage import RealStorage
from .variables import ScalarVariableSpec

#: Version of the block's layout; the loader refuses a block of another version or size.
SHARED_VERSION = 2
#: Roles of a value reference: not served by the loader, read from the buffer, an input (read and
#: set), an output the native refresh function computes before it is read.
ROLE_NONE, ROLE_READ, ROLE_INPUT, ROLE_COMPUTED = 0, 1, 2, 3
#: A native function of the fast path: (address of the function, address of its context).
NativeFunction = Tuple[int, int]
ATTACH_FUNCTION = "flexarm_loader_attach"


def declare_native_step(lib: ctypes.CDLL, prefix: str, context: Type[ctypes.Structure]) -> None:
    """Declare on `lib` the functions of a slave's step in C, which follow one convention (the plant's
    ``flexarm_plant``, the controllers' ``nn_controller``), with `context` the ctypes twin of their
    context: ``int <prefix>_step(context *, double h)`` takes the step without committing it
    (0: taken), ``void <prefix>_commit(context *)`` makes it the state, ``void <prefix>_publish(context *)``
    computes the outputs of the state, ``int <prefix>_refresh(context *)`` the computed outputs, and
    ``int <prefix>_native_step(void *, double h)`` is the loader's step (`native_functions`)."""
    context_p = ctypes.POINTER(context)
    for name, restype, argtypes in (("step", ctypes.c_int, [context_p, ctypes.c_double]),
                                    ("refresh", ctypes.c_int, [context_p]),
                                    ("commit", None, [context_p]), ("publish", None, [context_p])):
        function = getattr(lib, f"{prefix}_{name}")
        function.restype, function.argtypes = restype, argtypes


def native_functions(lib: ctypes.CDLL, prefix: str,
                     context: ctypes.Structure) -> Tuple[NativeFunction, NativeFunction]:
    """The loader's step and refresh functions (``<prefix>_native_step``, ``<prefix>_refresh`` of `lib`)
    with `context`, as `FastPath.use_native` takes them."""
    address = ctypes.addressof(context)
    step = ctypes.cast(getattr(lib, f"{prefix}_native_step"), ctypes.c_void_p).value
    refresh = ctypes.cast(getattr(lib, f"{prefix}_refresh"), ctypes.c_void_p).value
    assert step is not None and refresh is not None
    return (step, address), (refresh, address)


class SharedBlock(ctypes.Structure):
    """``flexarm_shared`` of the loader (same fields, same order)."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("stepping", ctypes.c_int32),
        ("time", ctypes.c_double),
        ("time_rtol", ctypes.c_double),
        ("time_atol", ctypes.c_double),
        ("n_vr", ctypes.c_size_t),
        ("real", ctypes.POINTER(ctypes.c_void_p)),
        ("role", ctypes.POINTER(ctypes.c_uint8)),
        ("low", ctypes.POINTER(ctypes.c_double)),
        ("high", ctypes.POINTER(ctypes.c_double)),
        ("step", ctypes.c_void_p),
        ("step_context", ctypes.c_void_p),
        ("refresh", ctypes.c_void_p),
        ("refresh_context", ctypes.c_void_p),
        ("n_parts", ctypes.c_size_t),
        ("parts", ctypes.c_void_p),
        ("restored", ctypes.c_void_p),
        ("restored_context", ctypes.c_void_p),
    ]


class StatePart(ctypes.Structure):
    """``flexarm_state_part`` of the loader: a part of a snapshot that changes without Python."""

    _fields_ = [("address", ctypes.c_void_p), ("size", ctypes.c_size_t), ("offset", ctypes.c_size_t)]


def loader_path(resources: str, model: str, platform: str = "linux64") -> Path:
    """The FMU's binary (our loader) next to its resources folder: binaries/<platform>/<model>.so,
    `platform` being ``linux64`` in an FMI 2.0 FMU, ``x86_64-linux`` in an FMI 3.0 one."""
    return Path(resources).parent / "binaries" / platform / f"{model}.so"


class FastPath:
    """A slave's shared block and the tables it points to."""

    def __init__(self) -> None:
        self.block = SharedBlock(version=SHARED_VERSION, time_rtol=TIME_RTOL, time_atol=TIME_ATOL)
        self.attached = False
        self.published = False
        self._computed: Collection[str] = ()
        self._changed: Mapping[str, np.ndarray] = {}
        self._parts: Optional[ctypes.Array] = None
        self._tables: Tuple[ctypes.Array, ...] = ()
        self._scalars: Sequence[ScalarVariableSpec] = ()

    @property
    def time_address(self) -> int:
        """Address of the slave's time in the block, for C code that reads it."""
        return ctypes.addressof(self.block) + SharedBlock.time.offset

    def attach(self, resources: Optional[str], model: str, platform: str = "linux64") -> bool:
        """Hand the block to the FMU's loader, if this slave is being constructed by it; whether it was.

        The loader is found only if it is already loaded (it is, when it constructs the slave);
        pythonfmu's own binary, without the attach function, leaves the slave on the Python path.
        """
        if os.environ.get("FLEXARM_NO_FAST_PATH") or not resources or not hasattr(os, "RTLD_NOLOAD"):
            return False
        try:
            library = ctypes.CDLL(str(loader_path(resources, model, platform)), mode=os.RTLD_NOLOAD | os.RTLD_NOW)
            attach = getattr(library, ATTACH_FUNCTION)
        except (OSError, AttributeError):
            return False
        attach.restype, attach.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_size_t]
        self.attached = attach(ctypes.addressof(self.block), ctypes.sizeof(self.block)) == 1
        return self.attached

    def publish(self, scalars: Sequence[ScalarVariableSpec], storage: RealStorage) -> None:
        """Fill the tables of every value reference (once; the buffer stops moving)."""
        if self.published:
            return
        storage.freeze()
        n = len(scalars)
        real, role = (ctypes.c_void_p * n)(), (ctypes.c_uint8 * n)()
        low, high = (ctypes.c_double * n)(), (ctypes.c_double * n)()
        for vr, spec in enumerate(scalars):
            if spec.kind is not float:
                continue
            real[vr] = storage.address(spec.base, spec.flat or 0)
            role[vr] = ROLE_INPUT if spec.causality == "input" else ROLE_NONE if spec.getter is not None else ROLE_READ
            low[vr] = -math.inf if spec.minimum is None else float(spec.minimum)
            high[vr] = math.inf if spec.maximum is None else float(spec.maximum)
        self._tables, self._scalars = (real, role, low, high), tuple(scalars)
        block = self.block
        block.real = ctypes.cast(real, ctypes.POINTER(ctypes.c_void_p))
        block.role = ctypes.cast(role, ctypes.POINTER(ctypes.c_uint8))
        block.low = ctypes.cast(low, ctypes.POINTER(ctypes.c_double))
        block.high = ctypes.cast(high, ctypes.POINTER(ctypes.c_double))
        block.n_vr = n
        self.published = True
        self._mark_computed()

    def use_native(self, step: Optional[NativeFunction], refresh: Optional[NativeFunction] = None,
                   computed: Collection[str] = (), restored: Optional[NativeFunction] = None,
                   changed: Mapping[str, np.ndarray] = {}) -> None:
        """Name the slave's native step and refresh functions (None: none), the getter outputs (base
        names) `refresh` computes, the native function the loader calls after restoring a state
        (None: none) and the arrays of the internal state (by their names there) the step changes in
        place. The caller keeps the contexts alive while they are named."""
        block = self.block
        block.step, block.step_context = step if step is not None else (None, None)
        block.refresh, block.refresh_context = refresh if refresh is not None else (None, None)
        block.restored, block.restored_context = restored if restored is not None else (None, None)
        self._computed = tuple(computed) if refresh is not None else ()
        self._changed = dict(changed) if step is not None else {}
        self._mark_computed()

    def describe_snapshot(self, snapshot: bytes, layout: StateLayout, storage: RealStorage,
                          internal: Mapping[str, np.ndarray]) -> None:
        """Write into the block the parts of `snapshot` (made by `layout` from `storage` and the internal
        state `internal`) that change without Python; none (the loader leaves the states to Python)
        when an array named with `use_native` is not the one in `internal` as a float64 C array."""
        time_at, reals_at, arrays = layout.positions(snapshot)
        parts = [(self.time_address, 8, time_at), (int(storage.values.ctypes.data), storage.values.nbytes, reals_at)]
        for name, array in self._changed.items():
            if (internal.get(name) is not array or name not in arrays or array.dtype != np.float64
                    or not array.flags.c_contiguous):
                parts = []
                break
            parts.append((int(array.ctypes.data), array.nbytes, arrays[name]))
        self._parts = (StatePart * len(parts))(*(StatePart(*part) for part in parts))
        self.block.parts, self.block.n_parts = ctypes.addressof(self._parts), len(parts)

    def _mark_computed(self) -> None:
        if not self.published:
            return
        role = self._tables[1]
        for vr, spec in enumerate(self._scalars):
            if spec.kind is float and spec.getter is not None:
                role[vr] = ROLE_COMPUTED if spec.base in self._computed else ROLE_NONE

    def set_stepping(self, stepping: bool) -> None:
        """Whether the loader may serve calls: in Step Mode, once the tables exist."""
        self.block.stepping = int(stepping and self.published)
