"""`FlexarmSlave`: the FMI entry points every slave of the project shares, on top of pythonfmu's `Fmi2Slave`.

Subclasses declare their variables (`FlexarmSlave.declare`, see :mod:`.variables`) and implement
`advance`; this class keeps the Real variables in one buffer (:mod:`.storage`), runs the FMI 2.0
state machine (:mod:`.lifecycle`), checks every value a host sets (:mod:`.validation`,
:mod:`.access`), saves and restores the FMU state (:mod:`.fmu_state`), shares its buffer, time and
state with the FMU's loader (:mod:`.fast_path`) and describes itself (:mod:`.model_description`).

Error handling across the binary boundary: pythonfmu's binary reports a Python exception as
fmi2Fatal and releases its reference to the Python instance while doing so, after which the
instance must not be used again. Input errors are not fatal: every FMI entry point logs an
`FmuInputError` raised below it at fmi2Error status and, when the slave runs inside the binary
(recognised by the ``logger`` handle the binary passes to the constructor), returns normally; the
FMU's loader library then reports fmi2Error for that call. Used directly from Python, the entry
points raise it.

``fmi2Reset`` needs no code here: pythonfmu's binary answers it by constructing a fresh Python
instance, so every variable is back at its start value.
"""
from abc import abstractmethod
from typing import Any, Callable, Dict, List, Mapping, NoReturn, Optional, Sequence, Set, Tuple, TypeVar, Union
from xml.etree.ElementTree import Element

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Status

from .about import AUTHOR, LICENSE, PACKAGE_VERSION
from .access import PlanCache, Reader, WritePlan, read_plan, write_plan
from .fast_path import FastPath, NativeFunction
from .fmi3_early_return import EarlyReturn
from .fmu_state import StateLayout
from .lifecycle import (
    INITIALIZATION,
    INSTANTIATED,
    STEPPING,
    TERMINATED,
    check_experiment,
    check_step,
    function_name,
    require_state,
)
from .model_description import model_description
from .storage import RealStorage
from .validation import FmuInputError
from .variables import Getter, ScalarVariableSpec, declare_scalars

Result = TypeVar("Result")


class FlexarmSlave(Fmi2Slave):
    """Base class of the project's slaves; subclasses declare variables and implement `advance`.

    Subclass hooks: `on_initialize()` (called by ``fmi2ExitInitializationMode``, or earlier when a
    host reads a variable in Initialization Mode, and again if values were set since: it must compute
    everything from the current values),
    `advance(t, h)` (the body of ``fmi2DoStep``) and, for state beyond the declared variables,
    `internal_state()` / `restore_internal_state(state)` (``fmi2GetFMUstate`` and
    ``fmi2SetFMUstate``); a slave with a step in C names it with `use_native`. Class attributes:
    `description`, `default_experiment` (dict with start_time, stop_time, step_size and optionally
    tolerance).

    The Real variables live in one buffer (:mod:`.storage`): an array variable is a view of it,
    which an assignment (``self.theta = ...``) fills in place, a scalar one is read and written as
    a Python float. Variables are declared in the constructor only.
    """

    description: str = ""
    default_experiment: Optional[Dict[str, float]] = None
    #: The FMI version whose binary calls this slave (the function names of the messages):
    #: ``fmi2``, or ``fmi3`` for the FMI 3.0 wrapper (:mod:`.fmi3_slave`).
    api = "fmi2"
    #: Whether the binary hands a message to the host's logger as a printf format (FMI 2.0 does).
    log_is_format = True
    #: The folder of the FMU's binary under binaries/ (FMI 2.0's name of the platform).
    binary_platform = "linux64"
    #: Whether `advance` may return `EarlyReturn` when `early_return_allowed` (FMI 3.0's
    #: mightReturnEarlyFromDoStep).
    might_return_early = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # Fmi2Slave.__init__ shadows these class attributes with None on the instance.
        self.description = type(self).description
        self.default_experiment = type(self).default_experiment
        self.author, self.license, self.version = AUTHOR, LICENSE, PACKAGE_VERSION
        self._inside_fmu_binary = "logger" in kwargs
        self._fast = FastPath()
        if self._inside_fmu_binary:
            self._fast.attach(self.resources, type(self).__name__, self.binary_platform)
        self._storage = RealStorage()
        self._scalars: List[ScalarVariableSpec] = []
        self._state_layout: Optional[StateLayout] = None
        self._parameter_slots: Optional[Union[slice, np.ndarray]] = None
        self._parameter_others: List[str] = []
        self._readers: PlanCache[Reader] = PlanCache(self._scalars, read_plan)
        self._writers: PlanCache[WritePlan] = PlanCache(self._scalars, write_plan)
        self._declared: Dict[str, str] = {}
        self._warned: Set[str] = set()
        self.state = INSTANTIATED
        self._initial_values_current = False
        self.time = 0.0
        self.start_time = 0.0
        self.stop_time: Optional[float] = None

    # ------------------------------------------------------------------ declaration
    def declare(self, name: str, causality: str, shape: Tuple[int, ...] = (), kind: type = float,
                unit: Optional[str] = None, start: Any = None, min: Optional[float] = None,
                max: Optional[float] = None, description: str = "", variability: Optional[str] = None,
                depends_on: Sequence[str] = (), getter: Optional[Getter] = None) -> None:
        """Create attribute ``self.<name>`` and register one FMI scalar variable per element.

        shape () gives a Python scalar attribute and the variable ``name``; other shapes give a numpy
        array and variables ``name[i]``, ``name[i,j]`` (1-based). `description` may use ``{i}``, ``{j}``,
        ``{k}`` for the 1-based indices. `depends_on` lists the inputs (base names) an output depends on
        directly; `getter(index)` computes an output element on demand instead of reading the array.
        ValueError for a declaration FMI 2.0 does not allow (:func:`.variables.declare_scalars`).
        """
        self._check_free(name)
        scalars, value = declare_scalars(name, causality, tuple(shape), kind, unit, start, min, max, description,
                                         variability, depends_on, getter, taken=self._declared)
        if kind is float:
            self._storage.add(name, value)
            self.__dict__.update(self._storage.views)     # the views of the grown buffer
        else:
            setattr(self, name, value)
        self._declared[name] = causality
        self._scalars.extend(scalars)
        self._state_layout = self._parameter_slots = None

    def declare_internal(self, name: str, shape: Tuple[int, ...] = ()) -> None:
        """Create attribute ``self.<name>``: a float64 array of `shape` (a float for ()) of the slave's
        own state, zero at first, kept in the buffer of the Real variables: saved and restored with
        the FMU state without `internal_state`, at a fixed address from initialization on (native
        code may hold it), not an FMI variable."""
        self._check_free(name)
        if name in self._declared or name in self._storage.layout:
            raise ValueError(f"{name!r} is already declared")
        self._storage.add(name, np.zeros(shape))
        self.__dict__.update(self._storage.views)
        self._state_layout = None

    def _check_free(self, name: str) -> None:
        """ValueError if `name` is an attribute of the class or the base classes' own instance attributes."""
        if hasattr(type(self), name) or (name in self.__dict__ and name not in self._storage.layout
                                         and name not in self._declared):
            raise ValueError(f"{name!r} cannot be declared: it is an attribute of {type(self).__name__}")

    def __setattr__(self, name: str, value: Any) -> None:
        """A declared Real variable is written into the buffer; other attributes as usual."""
        storage = self.__dict__.get("_storage")
        if storage is not None:
            if name in storage.views:
                storage.assign(name, value)
                return
            slot = storage.slots.get(name)
            if slot is not None:
                storage.write(slot, value)
                return
        object.__setattr__(self, name, value)

    def __getattr__(self, name: str) -> Any:
        """A declared scalar Real variable, read from the buffer (called for names not found otherwise)."""
        storage: Optional[RealStorage] = self.__dict__.get("_storage")
        slot = None if storage is None else storage.slots.get(name)
        if storage is None or slot is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return storage.read(slot)

    @property
    def time(self) -> float:
        """The slave's current time, kept in the block it shares with the loader."""
        return self._fast.block.time

    @time.setter
    def time(self, value: float) -> None:
        self._fast.block.time = value

    @property
    def time_address(self) -> int:
        """Address of `time` (a C double in the block shared with the loader), for C code that reads it."""
        return self._fast.time_address

    @property
    def state(self) -> str:
        """The FMI state (:mod:`.lifecycle`); entering Step Mode lets the loader serve calls."""
        return self._fmi_state

    @state.setter
    def state(self, value: str) -> None:
        self._fmi_state = value
        if value == STEPPING:
            self._fast.publish(self._scalars, self._storage)
        self._fast.set_stepping(value == STEPPING)

    def parameter_key(self) -> bytes:
        """Bytes that differ whenever the value of a parameter differs: what objects built from the
        parameters (a model, an integrator) can be kept by."""
        if self._parameter_slots is None:
            slots = [self._storage.layout[spec.base][0] + (spec.flat or 0) for spec in self._scalars
                     if spec.causality == "parameter" and spec.kind is float]
            contiguous = slots == list(range(slots[0], slots[0] + len(slots))) if slots else True
            self._parameter_slots = slice(slots[0], slots[-1] + 1) if slots and contiguous else np.array(slots, int)
            self._parameter_others = [name for name, causality in self._declared.items()
                                      if causality == "parameter" and name not in self._storage.layout]
        others = [np.asarray(getattr(self, name), dtype=np.int64).tobytes() for name in self._parameter_others]
        return b"".join([self._storage.values[self._parameter_slots].tobytes(), *others])

    def use_native(self, step: Optional[NativeFunction], refresh: Optional[NativeFunction] = None,
                   computed: Sequence[str] = (), restored: Optional[NativeFunction] = None,
                   changed: Mapping[str, np.ndarray] = {}) -> None:
        """Let the loader take steps with the C function `step` and compute the getter outputs
        `computed` with `refresh` (see :mod:`.fast_path`; None: Python does). `step` must do
        exactly what `advance` does when it returns 0 and change nothing otherwise, and change
        nothing outside the buffer but the arrays `changed` of `internal_state` (by name), which
        it changes in place; `restored`, called when the loader restored a state, does to the
        native context what `restore_internal_state` does. The caller keeps the contexts alive
        until it names others."""
        self._fast.use_native(step, refresh, computed, restored, changed)

    # ------------------------------------------------------------------ subclass hooks
    def on_initialize(self) -> None:
        """Check parameters together and compute calculated parameters and outputs at the start time."""

    @abstractmethod
    def advance(self, t: float, h: float) -> Union[bool, EarlyReturn]:
        """Advance from t to t + h; return False to report fmi2Discard, `EarlyReturn` when it stopped
        inside the step (only if `early_return_allowed`), raise FmuInputError for caller errors."""

    def internal_state(self) -> Dict[str, np.ndarray]:
        """The slave's state beyond its declared variables, the time and the FMI state (e.g. an
        integrator's state vector and carried step size), as named numpy arrays of numbers (copied
        into the snapshot at once). Override together with `restore_internal_state`."""
        return {}

    def restore_internal_state(self, state: Dict[str, np.ndarray]) -> None:
        """Restore what `internal_state` returned (arrays of the same dtype and shape). Called after the
        declared variables, the time and the FMI state are restored, so objects derived from the
        parameters can be rebuilt from the restored values; `state` may come from a fresh instance
        that was never initialized."""

    # ------------------------------------------------------------------ messages
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: Optional[str] = None,
            debug: Any = None) -> None:
        """Queue a message for the host; inside the FMU binary, ``%`` is escaped because the binary hands
        the text to the host's printf-style logger as the format string."""
        if self._inside_fmu_binary and self.log_is_format:
            msg = msg.replace("%", "%%")
        super().log(msg, status, category)

    def fmi_function(self, name: str) -> str:
        """The name of FMI function `name` (FMI 2.0 name without prefix) in the host's FMI version."""
        return function_name(self.api, name)

    def reject(self, msg: str) -> NoReturn:
        """Raise FmuInputError(msg); the FMI entry point it passes logs `msg` at fmi2Error status."""
        raise FmuInputError(msg)

    def warn_once(self, key: str, msg: str) -> None:
        """Log `msg` at fmi2Warning status the first time `key` is seen by this instance."""
        if key not in self._warned:
            self._warned.add(key)
            self.log(msg, Fmi2Status.warning)

    def _contained(self, call: Callable[[], Result], on_error: Callable[[], Result]) -> Result:
        """Run one FMI entry point; an FmuInputError is logged at fmi2Error status and, inside the FMU
        binary, becomes the return value `on_error()` so that the binary keeps the instance (see
        the module docstring)."""
        try:
            return call()
        except FmuInputError as error:
            self.log(str(error), Fmi2Status.error)
            if not self._inside_fmu_binary:
                raise
            return on_error()

    # ------------------------------------------------------------------ FMI state machine
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None) -> None:
        return self._contained(lambda: self._setup_experiment(start_time, stop_time), lambda: None)

    def _setup_experiment(self, start_time: float, stop_time: Optional[float]) -> None:
        function = self.fmi_function("SetupExperiment")
        require_state(function, self.state, INSTANTIATED)
        check_experiment(start_time, stop_time, function)
        self.start_time = self.time = float(start_time)
        self.stop_time = None if stop_time is None else float(stop_time)

    def enter_initialization_mode(self) -> None:
        return self._contained(self._enter_initialization_mode, lambda: None)

    def _enter_initialization_mode(self) -> None:
        require_state(self.fmi_function("EnterInitializationMode"), self.state, INSTANTIATED)
        self.state = INITIALIZATION
        self._initial_values_current = False

    def exit_initialization_mode(self) -> None:
        def call() -> None:
            require_state(self.fmi_function("ExitInitializationMode"), self.state, INITIALIZATION)
            self._compute_initial_values()
            self.state = STEPPING
        return self._contained(call, lambda: None)

    def _compute_initial_values(self) -> None:
        """Run `on_initialize` unless it already ran on the current values. In Initialization Mode a host
        may read the initial unknowns (outputs, calculated parameters; FMI 2.0 section 2.2.8) before
        fmi2ExitInitializationMode, e.g. to propagate them through connections, so a read there
        computes them; any set value makes them out of date again."""
        if not self._initial_values_current:
            self.on_initialize()
            self._initial_values_current = True

    def early_return_allowed(self) -> bool:
        """Whether `advance` may stop inside the step and return `EarlyReturn` (FMI 3.0 only, when
        the host allowed it: `fmi3_slave.Fmi3Slave`); never in FMI 2.0."""
        return False

    def do_step(self, current_time: float, step_size: float) -> Union[bool, EarlyReturn]:
        def call() -> Union[bool, EarlyReturn]:
            function = self.fmi_function("DoStep")
            require_state(function, self.state, STEPPING)
            check_step(current_time, step_size, self.time, function)
            completed = self.advance(float(current_time), float(step_size))
            if isinstance(completed, EarlyReturn):   # only when early_return_allowed()
                self.time = completed.time
                return completed
            if not isinstance(completed, (bool, np.bool_)):
                raise TypeError(f"{type(self).__name__}.advance must return True or False, not {completed!r}")
            if completed:
                self.time = float(current_time) + float(step_size)
            return bool(completed)
        return self._contained(call, lambda: False)

    def terminate(self) -> None:
        """fmi2Terminate; a second call is an error (the FMI 2.0 state machine does not allow
        fmi2Terminate in state terminated; fmi2Reset leaves that state)."""
        def call() -> None:
            if self.state == TERMINATED:
                raise FmuInputError(f"{self.fmi_function('Terminate')} is not allowed in state terminated "
                                    "(it was already called)")
            self.state = TERMINATED
        return self._contained(call, lambda: None)

    # ------------------------------------------------------------------ FMU state (see fmu_state)
    def _layout(self) -> StateLayout:
        if self._state_layout is None:
            self._state_layout = StateLayout(type(self).__name__, self._storage.layout, self._scalars)
        return self._state_layout

    def _get_fmu_state(self) -> bytes:
        """fmi2GetFMUstate: a complete snapshot, already in its serialized form."""
        layout, internal = self._layout(), self.internal_state()
        snapshot = layout.encode(self.state, self.time, self.start_time, self.stop_time, self._storage.values,
                                 [getattr(self, name) for name, *_ in layout.others], self._warned, internal)
        if self._fast.attached:
            self._fast.describe_snapshot(snapshot, layout, self._storage, internal)
        return snapshot

    def _set_fmu_state(self, state: bytes) -> None:
        """fmi2SetFMUstate: restore a snapshot of `_get_fmu_state` (of this or another instance of the
        same model); a foreign or corrupt state is refused with fmi2Error and changes nothing."""
        def call() -> None:
            snapshot = self._layout().decode(state, self.fmi_function("SetFMUstate"))
            self._storage.values[:] = snapshot.reals
            for name, value in snapshot.others.items():
                setattr(self, name, value)
            self.state, self.time = snapshot.state, snapshot.time
            self.__dict__.update(start_time=snapshot.start_time, stop_time=snapshot.stop_time,
                                 _warned=snapshot.warned, _initial_values_current=False)
            self.restore_internal_state(snapshot.internal)
        return self._contained(call, lambda: None)

    @staticmethod
    def _fmu_state_to_bytes(state: bytes) -> bytes:
        """fmi2SerializeFMUstate: the state object is its own serialized form."""
        return bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> bytes:
        """fmi2DeSerializeFMUstate: checked when it is set (`_set_fmu_state`)."""
        return bytes(data)

    # ------------------------------------------------------------------ get / set (see access)
    def _get(self, vrs: List[int], kind: type) -> List[Any]:
        return self._contained(lambda: self._read(vrs, kind), lambda: [kind(0)] * len(vrs))

    def _read(self, vrs: Sequence[int], kind: type) -> List[Any]:
        """The values of the scalar variables `vrs` of `kind`; FmuInputError for a bad reference."""
        read = self._readers.get(vrs, kind)
        if self.state == INITIALIZATION:
            self._compute_initial_values()
        return read(self)

    def _set(self, vrs: List[int], values: List[Any], kind: type) -> None:
        return self._contained(lambda: self._write(vrs, values, kind), lambda: None)

    def _write(self, vrs: Sequence[int], values: Sequence[Any], kind: type) -> None:
        """Set the scalar variables `vrs` of `kind`: every value is validated first, then all are
        assigned, so a rejected call (FmuInputError) changes nothing."""
        plan = self._writers.get(vrs, kind)
        if len(values) != len(plan.specs):
            raise FmuInputError(f"{len(values)} values given for {len(plan.specs)} value references")
        if plan.specs and self.state == TERMINATED:
            raise FmuInputError(f"{plan.specs[0].name} cannot be set after {self.fmi_function('Terminate')}")
        if plan.fixed is not None and self.state == STEPPING:
            raise FmuInputError(f"{plan.fixed.name} is a fixed parameter and cannot be changed after "
                                "initialization")
        plan.check(values)
        plan.write(self, values)
        self._initial_values_current = False

    def get_real(self, vrs: List[int]) -> List[float]:
        return self._get(vrs, float)

    def get_integer(self, vrs: List[int]) -> List[int]:
        return self._get(vrs, int)

    def get_boolean(self, vrs: List[int]) -> List[bool]:
        return self._get(vrs, bool)

    def get_string(self, vrs: List[int]) -> List[str]:
        return self._get(vrs, str)

    def set_real(self, vrs: List[int], values: List[float]) -> None:
        return self._set(vrs, values, float)

    def set_integer(self, vrs: List[int], values: List[int]) -> None:
        return self._set(vrs, values, int)

    def set_boolean(self, vrs: List[int], values: List[bool]) -> None:
        return self._set(vrs, values, bool)

    def set_string(self, vrs: List[int], values: List[str]) -> None:
        return self._set(vrs, values, str)

    def value_reference(self, name: str) -> int:
        """Value reference of the scalar variable with structured name `name`."""
        for vr, spec in enumerate(self._scalars):
            if spec.name == name:
                return vr
        raise KeyError(name)

    @property
    def scalar_variables(self) -> Tuple[ScalarVariableSpec, ...]:
        """The FMI scalar variables in value-reference order (value reference = position)."""
        return tuple(self._scalars)

    # ------------------------------------------------------------------ modelDescription.xml
    def to_xml(self, model_options: Optional[Dict[str, str]] = None) -> Element:
        """The complete FMI 2.0 modelDescription (see :mod:`.model_description`)."""
        return model_description(type(self).__name__, self.description, self._scalars, self.start_values(),
                                 self.log_categories, self.default_experiment)

    def start_values(self) -> Dict[int, Any]:
        """{value reference: current value} of the variables with a start value (parameters, inputs)."""
        return {vr: read_plan(self._scalars, [vr], spec.kind)(self)[0]
                for vr, spec in enumerate(self._scalars) if spec.has_start}
