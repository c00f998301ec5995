"""Base class of every flexarm-cosim co-simulation slave.

`FlexarmSlave` sits on top of `pythonfmu.Fmi2Slave` and adds what pythonfmu leaves to each model:

* array-valued variables declared in one call (`declare`), exposed as FMI scalar variables with
  structured names (``tau[1]``, ``delta[2,4]``), each with unit, description and bounds;
* validation of every value a host sets (finite, inside [min, max], integral for Integer variables,
  fixed parameters frozen after initialization) before anything changes;
* the FMI 2.0 co-simulation state machine (instantiated, initialization, stepping, terminated) and
  the checks of ``fmi2DoStep`` (step size, communication point);
* a complete modelDescription.xml: unit definitions, model structure with output dependencies,
  default experiment and generation information.

Error handling across the binary boundary: pythonfmu's binary reports a Python exception as
fmi2Fatal and releases its reference to the Python instance while doing so, after which the
instance must not be used again. Input errors are not fatal, so when the slave runs inside the
binary (recognised by the ``logger`` handle the binary passes to the constructor) the FMI entry
points log an `FmuInputError` at fmi2Error status and return normally; the FMU's loader library
then reports fmi2Error for that call. Used directly from Python, the entry points raise it.

``fmi2Reset`` needs no code here: pythonfmu's binary answers it by constructing a fresh Python
instance, so every variable is back at its start value.

FMU state (``fmi2GetFMUstate`` and the serialization functions): pythonfmu 0.7.0's binary implements
them by calling ``_get_fmu_state()`` on the instance (the returned Python object is the
``fmi2FMUstate``, freed by ``fmi2FreeFMUstate``), ``_set_fmu_state(state)``, and the class methods
``_fmu_state_to_bytes(state)`` / ``_fmu_state_from_bytes(data)``. Here the state object is already
its serialized form, JSON bytes in which floats are written with ``repr`` (exact round trip): a
snapshot that later changes of the instance cannot alter, and serialization is the identity. It
holds every declared variable, the time, the FMI state, the warnings already given and what the
subclass returns from `FlexarmSlave.internal_state`.
"""
from __future__ import annotations

import datetime
import itertools
import json
import math
import os
import re
import uuid
from abc import abstractmethod
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple
from xml.etree.ElementTree import Element, SubElement, tostring

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu import __version__ as PYTHONFMU_VERSION
from pythonfmu.enums import Fmi2Status

PACKAGE_VERSION = "0.1.0"
AUTHOR = "flexarm-cosim contributors"
LICENSE = "BSD-2-Clause"

CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")

#: FMI 2.0 state names of a co-simulation slave (the subset a slave can observe itself).
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = (
    "instantiated", "initialization", "stepping", "terminated")

#: Exponents of the SI base units (FMI 2.0 BaseUnit attributes) of each unit symbol our slaves use.
_SYMBOL_EXPONENTS: Dict[str, Dict[str, int]] = {
    "1": {},
    "kg": {"kg": 1},
    "m": {"m": 1},
    "s": {"s": 1},
    "A": {"A": 1},
    "K": {"K": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "Hz": {"s": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "Pa": {"kg": 1, "m": -1, "s": -2},
}
_BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FACTOR = re.compile(r"^([A-Za-z]+|1)(-?\d+)?$")

DEGREES_PER_RADIAN = 180.0 / math.pi

#: FMI 2.0 type element of each variable kind.
_FMI_TYPES = {float: "Real", int: "Integer", bool: "Boolean", str: "String"}

#: Version tag of the serialized FMU state; a state of another format or model is refused.
STATE_FORMAT = "flexarm-fmu-state/1"

#: Access plans an instance keeps per operation and type (hosts reuse a few value-reference lists).
PLAN_CACHE_SIZE = 64

#: Relative and absolute tolerance of the communication point check in `do_step`.
TIME_RTOL = 1e-9
TIME_ATOL = 1e-12


class FmuInputError(ValueError):
    """An error made by the caller of the FMU (bad value, call out of order); the instance stays usable."""


def display_unit(unit: str) -> Optional[str]:
    """Name of the display unit in degrees of an angle unit (``rad`` -> ``deg``, ``rad/s2`` ->
    ``deg/s2``), whose value is DEGREES_PER_RADIAN times the value in `unit`; None for other units."""
    numerator, _, denominator = unit.partition("/")
    if numerator != "rad":
        return None
    return "deg" + (f"/{denominator}" if denominator else "")


def base_unit_exponents(unit: str) -> Dict[str, int]:
    """SI base unit exponents of a unit string in FMI/Modelica syntax, e.g. ``"N.m.s/rad"``.

    The syntax is factors joined by ``.``, optionally one ``/`` with further factors below it, each factor
    a symbol of `_SYMBOL_EXPONENTS` with an optional integer exponent (``rad/s2``, ``kg.m2``, ``1/s``).
    """
    numerator, slash, denominator = unit.partition("/")
    if not numerator or (slash and not denominator):
        raise ValueError(f"unit {unit!r} lacks a numerator or denominator")
    exponents: Dict[str, int] = {}
    for sign, part in ((1, numerator), (-1, denominator)):
        if not part:
            continue
        for factor in part.split("."):
            match = _FACTOR.match(factor)
            if match is None or match.group(1) not in _SYMBOL_EXPONENTS:
                raise ValueError(f"unknown unit factor {factor!r} in unit {unit!r}")
            power = sign * int(match.group(2) or 1)
            for base, exponent in _SYMBOL_EXPONENTS[match.group(1)].items():
                exponents[base] = exponents.get(base, 0) + power * exponent
    return {base: exponents[base] for base in _BASE_UNIT_ORDER if exponents.get(base, 0) != 0}


@dataclass(frozen=True)
class ScalarVariableSpec:
    """One FMI scalar variable: element `index` of the declared array `base`, at position `flat` of the
    flattened (C-order) array, or the scalar attribute `base` (`index` () and `flat` None)."""

    name: str
    base: str
    index: Tuple[int, ...]
    causality: str
    variability: str
    kind: type
    unit: Optional[str]
    minimum: Optional[float]
    maximum: Optional[float]
    description: str
    depends_on: Tuple[str, ...]
    getter: Optional[Callable[[Tuple[int, ...]], Any]]
    flat: Optional[int]

    @property
    def fmi_type(self) -> str:
        return _FMI_TYPES[self.kind]

    @property
    def initial(self) -> Optional[str]:
        """FMI 2.0 ``initial`` attribute (none for inputs, whose start value is always exact)."""
        return {"parameter": "exact", "input": None}.get(self.causality, "calculated")

    @property
    def has_start(self) -> bool:
        return self.causality in ("parameter", "input")


def _structured_name(base: str, index: Tuple[int, ...]) -> str:
    return base if not index else f"{base}[{','.join(str(i + 1) for i in index)}]"


def _format_value(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))


class FlexarmSlave(Fmi2Slave):
    """Base class of the project's slaves; subclasses declare variables and implement `advance`.

    Subclass hooks: `on_initialize()` (called by ``fmi2ExitInitializationMode``, or earlier when a
    host reads a variable in Initialization Mode, and again if values were set since: it must compute
    everything from the current values),
    `advance(t, h)` (the body of ``fmi2DoStep``) and, for state beyond the declared variables,
    `internal_state()` / `restore_internal_state(state)` (``fmi2GetFMUstate`` and
    ``fmi2SetFMUstate``). Class attributes: `description`,
    `default_experiment` (dict with start_time, stop_time, step_size and optionally tolerance).
    """

    description: str = ""
    default_experiment: Optional[Dict[str, float]] = None

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Fmi2Slave.__init__ shadows these class attributes with None on the instance.
        self.description = type(self).description
        self.default_experiment = type(self).default_experiment
        self.author, self.license, self.version = AUTHOR, LICENSE, PACKAGE_VERSION
        self._inside_fmu_binary = "logger" in kwargs
        self._scalars: List[ScalarVariableSpec] = []
        self._read_plans: Dict[type, Dict[tuple, Any]] = {kind: {} for kind in _FMI_TYPES}
        self._write_plans: Dict[type, Dict[tuple, Any]] = {kind: {} for kind in _FMI_TYPES}
        self._declared: Dict[str, str] = {}
        self._warned: set = set()
        self.state = INSTANTIATED
        self._initial_values_current = False
        self.time = 0.0
        self.start_time = 0.0
        self.stop_time: Optional[float] = None

    # ------------------------------------------------------------------ declaration
    def declare(self, name: str, causality: str, shape: Tuple[int, ...] = (), kind: type = float,
                unit: Optional[str] = None, start: Any = None, min: Optional[float] = None,
                max: Optional[float] = None, description: str = "", variability: Optional[str] = None,
                depends_on: Sequence[str] = (), getter: Optional[Callable] = None) -> None:
        """Create attribute ``self.<name>`` and register one FMI scalar variable per element.

        shape () gives a Python scalar attribute and the variable ``name``; other shapes give a numpy
        array and variables ``name[i]``, ``name[i,j]`` (1-based). `description` may use ``{i}``, ``{j}``,
        ``{k}`` for the 1-based indices. `depends_on` lists the inputs (base names) an output depends on
        directly; `getter(index)` computes an output element on demand instead of reading the array.
        """
        shape = tuple(shape)
        if name in self._declared or not name.isidentifier():
            raise ValueError(f"variable name {name!r} is invalid or already declared")
        if causality not in CAUSALITIES:
            raise ValueError(f"{name}: causality must be one of {CAUSALITIES}, not {causality!r}")
        if kind not in (float, int, bool):
            raise ValueError(f"{name}: kind must be float, int or bool")
        if not description:
            raise ValueError(f"{name}: a description is required")
        if kind is float and not unit:
            raise ValueError(f"{name}: a unit is required for a Real variable (\"1\" if dimensionless)")
        if kind is not float and unit:
            raise ValueError(f"{name}: only Real variables carry a unit")
        if unit:
            base_unit_exponents(unit)
        if depends_on and causality != "output":
            raise ValueError(f"{name}: only outputs declare depends_on")
        if getter is not None and causality not in ("output", "local", "calculatedParameter"):
            raise ValueError(f"{name}: a getter is only allowed for computed variables")
        variability = self._variability(name, causality, kind, variability)
        if (causality in ("parameter", "input")) != (start is not None):
            raise ValueError(f"{name}: a start value is required for parameters and inputs "
                             f"and not allowed otherwise")

        dtype = {float: float, int: np.int64, bool: bool}[kind]
        initial_values = np.broadcast_to(np.asarray(0 if start is None else start, dtype=dtype), shape)
        self._declared[name] = causality
        new_scalars = []
        for flat, index in enumerate(itertools.product(*(range(n) for n in shape))):
            try:
                text = description.format(**dict(zip("ijk", (i + 1 for i in index))))
            except (KeyError, IndexError) as error:
                raise ValueError(f"{name}: description placeholder {error} does not match shape {shape}")
            spec = ScalarVariableSpec(
                name=_structured_name(name, index), base=name, index=index, causality=causality,
                variability=variability, kind=kind, unit=unit, minimum=min, maximum=max,
                description=text, depends_on=tuple(depends_on), getter=getter,
                flat=flat if shape else None)
            if start is not None:
                problem = self._problem(spec, initial_values[index])
                if problem:
                    raise ValueError(f"start value of {spec.name}: {problem}")
            new_scalars.append(spec)
        self._scalars.extend(new_scalars)
        value = kind(initial_values[()]) if shape == () else initial_values.copy()
        setattr(self, name, value)

    @staticmethod
    def _variability(name: str, causality: str, kind: type, variability: Optional[str]) -> str:
        """Default variability per causality, and the FMI 2.0 rules on explicit choices."""
        if causality in ("parameter", "calculatedParameter"):
            variability = variability or "fixed"
            allowed = ("fixed", "tunable")
        else:
            default = "continuous" if kind is float else "discrete"
            variability = variability or default
            allowed = (default,)
        if variability not in allowed:
            raise ValueError(f"{name}: variability {variability!r} is not allowed for a {causality} here")
        return variability

    # ------------------------------------------------------------------ subclass hooks
    def on_initialize(self) -> None:
        """Check parameters together and compute calculated parameters and outputs at the start time."""

    @abstractmethod
    def advance(self, t: float, h: float) -> bool:
        """Advance from t to t + h; return False to report fmi2Discard, raise FmuInputError for caller errors."""

    # ------------------------------------------------------------------ messages
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: Optional[str] = None, debug=None):
        """Queue a message for the host; inside the FMU binary, ``%`` is escaped because the binary hands
        the text to the host's printf-style logger as the format string."""
        if self._inside_fmu_binary:
            msg = msg.replace("%", "%%")
        super().log(msg, status, category)

    def reject(self, msg: str) -> None:
        """Log `msg` at fmi2Error status and raise FmuInputError(msg)."""
        self.log(msg, Fmi2Status.error)
        raise FmuInputError(msg)

    def warn_once(self, key: str, msg: str) -> None:
        """Log `msg` at fmi2Warning status the first time `key` is seen by this instance."""
        if key not in self._warned:
            self._warned.add(key)
            self.log(msg, Fmi2Status.warning)

    def _contained(self, call: Callable[[], Any], on_error: Callable[[], Any]) -> Any:
        """Run one FMI entry point; inside the FMU binary an FmuInputError (already logged) becomes the
        return value `on_error()` so that the binary keeps the instance (see the module docstring)."""
        try:
            return call()
        except FmuInputError:
            if not self._inside_fmu_binary:
                raise
            return on_error()

    # ------------------------------------------------------------------ FMI state machine
    def _require_state(self, function: str, *states: str) -> None:
        if self.state not in states:
            self.reject(f"{function} is not allowed in state {self.state} (allowed in: {', '.join(states)})")

    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None):
        def call():
            self._require_state("fmi2SetupExperiment", INSTANTIATED)
            if not math.isfinite(start_time) or (stop_time is not None and not stop_time >= start_time):
                self.reject(f"fmi2SetupExperiment: invalid start time {start_time!r} / stop time {stop_time!r}")
            self.start_time = self.time = float(start_time)
            self.stop_time = None if stop_time is None else float(stop_time)
        return self._contained(call, lambda: None)

    def enter_initialization_mode(self):
        def call():
            self._require_state("fmi2EnterInitializationMode", INSTANTIATED)
            self.state = INITIALIZATION
            self._initial_values_current = False
        return self._contained(call, lambda: None)

    def exit_initialization_mode(self):
        def call():
            self._require_state("fmi2ExitInitializationMode", INITIALIZATION)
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

    def do_step(self, current_time: float, step_size: float) -> bool:
        def call():
            self._require_state("fmi2DoStep", STEPPING)
            if not (math.isfinite(step_size) and step_size > 0.0):
                self.reject(f"fmi2DoStep: communication step size {step_size!r} must be finite and > 0")
            tolerance = TIME_RTOL * max(1.0, abs(self.time)) + TIME_ATOL
            if not (math.isfinite(current_time) and abs(current_time - self.time) <= tolerance):
                self.reject(f"fmi2DoStep: communication point {current_time!r} differs from "
                            f"the slave time {self.time!r}")
            completed = self.advance(float(current_time), float(step_size))
            if not isinstance(completed, (bool, np.bool_)):
                raise TypeError(f"{type(self).__name__}.advance must return True or False, not {completed!r}")
            if completed:
                self.time = float(current_time) + float(step_size)
            return bool(completed)
        return self._contained(call, lambda: False)

    def terminate(self):
        """fmi2Terminate; a second call is an error (the FMI 2.0 state machine does not allow
        fmi2Terminate in state terminated; fmi2Reset leaves that state)."""
        def call():
            if self.state == TERMINATED:
                self.reject("fmi2Terminate is not allowed in state terminated (it was already called)")
            self.state = TERMINATED
        return self._contained(call, lambda: None)

    # ------------------------------------------------------------------ FMU state
    def internal_state(self) -> Dict[str, Any]:
        """The slave's state beyond its declared variables, the time and the FMI state (e.g. an
        integrator's state vector and carried step size), as a dict of numbers, strings, None, numpy
        arrays and lists or dicts of these. Override together with `restore_internal_state`."""
        return {}

    def restore_internal_state(self, state: Dict[str, Any]) -> None:
        """Restore what `internal_state` returned (arrays come back as numpy arrays). Called after the
        declared variables, the time and the FMI state are restored, so objects derived from the
        parameters can be rebuilt from the restored values; `state` may come from a fresh instance
        that was never initialized."""

    def _get_fmu_state(self) -> bytes:
        """fmi2GetFMUstate: a complete snapshot, already in its serialized form (see module docstring)."""
        snapshot = dict(format=STATE_FORMAT, model=type(self).__name__, state=self.state, time=self.time,
                        start_time=self.start_time, stop_time=self.stop_time, warned=sorted(self._warned),
                        variables={name: getattr(self, name) for name in self._declared},
                        internal=self.internal_state())
        return json.dumps(snapshot, default=_encode_state_value, sort_keys=True).encode("utf-8")

    def _set_fmu_state(self, state: bytes) -> None:
        """fmi2SetFMUstate: restore a snapshot of `_get_fmu_state` (of this or another instance of the
        same model); a foreign or corrupt state is refused with fmi2Error and changes nothing."""
        def call():
            snapshot = self._decoded_snapshot(state)
            values = {name: self._restored_value(name, value) for name, value in snapshot["variables"].items()}
            for name, value in values.items():
                setattr(self, name, value)
            self.state, self.time = snapshot["state"], float(snapshot["time"])
            self.start_time = float(snapshot["start_time"])
            self.stop_time = None if snapshot["stop_time"] is None else float(snapshot["stop_time"])
            self._warned = set(snapshot["warned"])
            self._initial_values_current = False
            self.restore_internal_state(snapshot["internal"])
        return self._contained(call, lambda: None)

    @staticmethod
    def _fmu_state_to_bytes(state: bytes) -> bytes:
        """fmi2SerializeFMUstate: the state object is its own serialized form."""
        return bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> bytes:
        """fmi2DeSerializeFMUstate: checked when it is set (`_set_fmu_state`)."""
        return bytes(data)

    def _decoded_snapshot(self, state: bytes) -> Dict[str, Any]:
        try:
            snapshot = json.loads(bytes(state).decode("utf-8"), object_hook=_decode_state_value)
        except (TypeError, ValueError) as error:
            self.reject(f"fmi2SetFMUstate: the state is not a serialized {type(self).__name__} state ({error})")
        if not isinstance(snapshot, dict) or snapshot.get("format") != STATE_FORMAT or \
                snapshot.get("model") != type(self).__name__:
            self.reject(f"fmi2SetFMUstate: the state is not a {STATE_FORMAT} state of {type(self).__name__}")
        if set(snapshot["variables"]) != set(self._declared) or snapshot["state"] not in (
                INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED):
            self.reject(f"fmi2SetFMUstate: the state was saved by another version of {type(self).__name__}")
        return snapshot

    def _restored_value(self, name: str, value: Any) -> Any:
        """`value` of a snapshot as the type and shape of declared variable `name`."""
        current = getattr(self, name)
        if isinstance(current, np.ndarray):
            restored = np.asarray(value, dtype=current.dtype)
            if restored.shape != current.shape:
                self.reject(f"fmi2SetFMUstate: {name} has shape {restored.shape}, not {current.shape}")
            return restored.copy()
        kind = next(spec.kind for spec in self._scalars if spec.base == name)
        return kind(value)

    # ------------------------------------------------------------------ get / set
    def _spec(self, vr: int, kind: type) -> ScalarVariableSpec:
        if not 0 <= vr < len(self._scalars):
            self.reject(f"value reference {vr} does not exist")
        spec = self._scalars[vr]
        if spec.kind is not kind:
            self.reject(f"value reference {vr} ({spec.name}) is a {spec.fmi_type}, not a {_FMI_TYPES[kind]}")
        return spec

    def _problem(self, spec: ScalarVariableSpec, value: Any) -> Optional[str]:
        """Why `value` is not a legal value of `spec`, or None."""
        if spec.kind is bool:
            return None if value in (0, 1) else f"{value!r} is not a Boolean"
        try:
            number = float(value)
        except (TypeError, ValueError):
            return f"{value!r} is not a number"
        if not math.isfinite(number):
            return f"{value!r} is not finite"
        if spec.kind is int and not (number.is_integer() and -2**31 <= number < 2**31):
            return f"{value!r} is not a 32-bit integer"
        if (spec.minimum is not None and number < spec.minimum) or \
                (spec.maximum is not None and number > spec.maximum):
            return f"{value!r} is outside [{spec.minimum}, {spec.maximum}]"
        return None

    def _plan(self, cache: Dict[tuple, Any], vrs: Sequence[int], kind: type, build: Callable) -> Any:
        """The access plan of `vrs` from `cache`, built (and checked) by `build` on first use."""
        key = tuple(vrs)
        plan = cache.get(key)
        if plan is None:
            plan = build(key, kind)
            if len(cache) >= PLAN_CACHE_SIZE:
                cache.clear()
            cache[key] = plan
        return plan

    def _read_plan(self, vrs: Sequence[int], kind: type) -> Callable[["FlexarmSlave"], List[Any]]:
        """A function returning the values of `vrs` from a slave: one array operation per run of
        elements of one declared variable (see `_reader`)."""
        specs = [self._spec(vr, kind) for vr in vrs]
        readers = [_reader(run, kind, sum(spec.base == run[0].base for spec in self._scalars))
                   for _, run in _runs(specs)]
        if len(readers) == 1:
            return readers[0]

        def read(slave):
            values = []
            for reader in readers:
                values += reader(slave)
            return values
        return read

    def _write_plan(self, vrs: Sequence[int], kind: type) -> "_WritePlan":
        """What setting `vrs` needs: the checks that do not depend on the values or the state
        done now, bounds and the first fixed parameter for the others, and the writers."""
        specs = tuple(self._spec(vr, kind) for vr in vrs)
        for spec in specs:
            if spec.causality not in ("parameter", "input"):
                self.reject(f"{spec.name} is a {spec.causality} and cannot be set")
        fixed = next((spec for spec in specs if spec.causality == "parameter" and spec.variability == "fixed"),
                     None)
        return _WritePlan(
            specs=specs, fixed=fixed,
            lows=tuple(-math.inf if spec.minimum is None else float(spec.minimum) for spec in specs),
            highs=tuple(math.inf if spec.maximum is None else float(spec.maximum) for spec in specs),
            writers=tuple(_writer(run, start, kind) for start, run in _runs(list(specs))))

    def _get(self, vrs: List[int], kind: type) -> List[Any]:
        def call():
            read = self._plan(self._read_plans[kind], vrs, kind, self._read_plan)
            if self.state == INITIALIZATION:
                self._compute_initial_values()
            return read(self)
        return self._contained(call, lambda: [kind(0)] * len(vrs))

    def _set(self, vrs: List[int], values: List[Any], kind: type) -> None:
        """Validate every value first, then assign them all, so a rejected call changes nothing."""
        def call():
            plan = self._plan(self._write_plans[kind], vrs, kind, self._write_plan)
            if len(values) != len(plan.specs):
                self.reject(f"{len(values)} values given for {len(plan.specs)} value references")
            if plan.specs and self.state == TERMINATED:
                self.reject(f"{plan.specs[0].name} cannot be set after fmi2Terminate")
            if plan.fixed is not None and self.state == STEPPING:
                self.reject(f"{plan.fixed.name} is a fixed parameter and cannot be changed after initialization")
            if kind is not float or not _finite_within(values, plan.lows, plan.highs):
                for spec, value in zip(plan.specs, values):
                    problem = self._problem(spec, value)
                    if problem:
                        self.reject(f"{spec.name} = {value!r} rejected: {problem}")
            for write in plan.writers:
                write(self, values)
            self._initial_values_current = False
        return self._contained(call, lambda: None)

    def get_real(self, vrs):
        return self._get(vrs, float)

    def get_integer(self, vrs):
        return self._get(vrs, int)

    def get_boolean(self, vrs):
        return self._get(vrs, bool)

    def set_real(self, vrs, values):
        return self._set(vrs, values, float)

    def set_integer(self, vrs, values):
        return self._set(vrs, values, int)

    def set_boolean(self, vrs, values):
        return self._set(vrs, values, bool)

    def get_string(self, vrs):
        return self._get(vrs, str)

    def set_string(self, vrs, values):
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
        """The complete FMI 2.0 modelDescription (pythonfmu's builder serialises this element)."""
        model_name = type(self).__name__
        variables = self._model_variables_xml()
        structure = self._model_structure_xml()
        digest_source = model_name + PACKAGE_VERSION + tostring(variables, "unicode") + \
            tostring(structure, "unicode")
        root = Element("fmiModelDescription", dict(
            fmiVersion="2.0", modelName=model_name,
            guid="{%s}" % uuid.uuid5(uuid.NAMESPACE_URL, digest_source),
            description=self.description, author=AUTHOR, license=LICENSE, version=PACKAGE_VERSION,
            generationTool=f"flexarm-cosim {PACKAGE_VERSION} (pythonfmu {PYTHONFMU_VERSION})",
            generationDateAndTime=generation_time(), variableNamingConvention="structured"))
        SubElement(root, "CoSimulation", dict(
            modelIdentifier=model_name, needsExecutionTool="true",
            canHandleVariableCommunicationStepSize="true", canInterpolateInputs="false",
            canBeInstantiatedOnlyOncePerProcess="false", canNotUseMemoryManagementFunctions="true",
            canGetAndSetFMUstate="true", canSerializeFMUstate="true"))
        root.append(self._unit_definitions_xml())
        categories = SubElement(root, "LogCategories")
        for name, text in self.log_categories.items():
            SubElement(categories, "Category", dict(name=name, description=text))
        if self.default_experiment:
            names = dict(start_time="startTime", stop_time="stopTime", step_size="stepSize",
                         tolerance="tolerance")
            SubElement(root, "DefaultExperiment",
                       {names[key]: repr(float(value)) for key, value in self.default_experiment.items()})
        root.append(variables)
        root.append(structure)
        return root

    def _unit_definitions_xml(self) -> Element:
        node = Element("UnitDefinitions")
        for unit in sorted({spec.unit for spec in self._scalars if spec.unit}):
            exponents = base_unit_exponents(unit)
            unit_node = SubElement(node, "Unit", dict(name=unit))
            SubElement(unit_node, "BaseUnit", {base: str(power) for base, power in exponents.items()})
            if display_unit(unit):
                SubElement(unit_node, "DisplayUnit", dict(name=display_unit(unit), factor=repr(DEGREES_PER_RADIAN)))
        return node

    def _model_variables_xml(self) -> Element:
        node = Element("ModelVariables")
        for vr, spec in enumerate(self._scalars):
            attributes = dict(name=spec.name, valueReference=str(vr), description=spec.description,
                              causality=spec.causality, variability=spec.variability)
            if spec.initial:
                attributes["initial"] = spec.initial
            variable = SubElement(node, "ScalarVariable", attributes)
            typed = {}
            if spec.unit:
                typed["unit"] = spec.unit
                if display_unit(spec.unit):
                    typed["displayUnit"] = display_unit(spec.unit)
            if spec.minimum is not None:
                typed["min"] = _format_value(spec.kind(spec.minimum))
            if spec.maximum is not None:
                typed["max"] = _format_value(spec.kind(spec.maximum))
            if spec.has_start:
                typed["start"] = _format_value(self._read_plan([vr], spec.kind)(self)[0])
            SubElement(variable, spec.fmi_type, typed)
        return node

    def _model_structure_xml(self) -> Element:
        """Outputs with their direct input dependencies; InitialUnknowns without a dependencies
        attribute, which FMI 2.0 defines as "depends on all knowns"."""
        node = Element("ModelStructure")
        inputs: Dict[str, List[int]] = {}
        for vr, spec in enumerate(self._scalars):
            if spec.causality == "input":
                inputs.setdefault(spec.base, []).append(vr + 1)
        outputs = [(vr + 1, spec) for vr, spec in enumerate(self._scalars) if spec.causality == "output"]
        if outputs:
            outputs_node = SubElement(node, "Outputs")
            for index, spec in outputs:
                unknown = [name for name in spec.depends_on if name not in inputs]
                if unknown:
                    raise ValueError(f"{spec.name} depends on {unknown}, which are not inputs")
                dependencies = sorted(i for name in spec.depends_on for i in inputs[name])
                SubElement(outputs_node, "Unknown",
                           dict(index=str(index), dependencies=" ".join(map(str, dependencies))))
        initial = [vr + 1 for vr, spec in enumerate(self._scalars)
                   if spec.causality in ("output", "calculatedParameter")]
        if initial:
            initial_node = SubElement(node, "InitialUnknowns")
            for index in initial:
                SubElement(initial_node, "Unknown", dict(index=str(index)))
        return node


# ---------------------------------------------------------------------- access plans of get / set
# fmi2Get*/fmi2Set* are called with the same value-reference lists at every communication step, so
# each list is translated once into a plan: runs of consecutive elements of one declared variable,
# each read or written by one numpy operation on the variable's array.

def _runs(specs: Sequence[ScalarVariableSpec]) -> List[Tuple[int, List[ScalarVariableSpec]]]:
    """`specs` split into runs of consecutive entries of one declared variable, as (position of the
    run in `specs`, run)."""
    runs: List[Tuple[int, List[ScalarVariableSpec]]] = []
    for position, spec in enumerate(specs):
        if runs and runs[-1][1][0].base == spec.base:
            runs[-1][1].append(spec)
        else:
            runs.append((position, [spec]))
    return runs


def _selector(flats: List[int]) -> Any:
    """Positions in a flattened array as a slice when they are ascending and consecutive, else an
    index array."""
    if flats == list(range(flats[0], flats[0] + len(flats))):
        return slice(flats[0], flats[0] + len(flats))
    return np.array(flats)


def _reader(run: List[ScalarVariableSpec], kind: type, size: int) -> Callable[[Any], List[Any]]:
    """A function returning the values of `run` (elements of one declared variable of `size`
    elements) from a slave, as Python numbers of `kind`."""
    first = run[0]
    base, getter = first.base, first.getter
    if getter is not None:
        indices = [spec.index for spec in run]
        return lambda slave: [kind(getter(index)) for index in indices]
    if first.flat is None:
        count = len(run)
        return lambda slave: [kind(getattr(slave, base))] * count
    flats = [spec.flat for spec in run]
    vector = len(first.index) == 1
    if flats == list(range(size)):
        if vector:
            return lambda slave: getattr(slave, base).tolist()
        return lambda slave: getattr(slave, base).ravel().tolist()
    select = _selector(flats)
    if vector:
        return lambda slave: getattr(slave, base)[select].tolist()
    return lambda slave: getattr(slave, base).ravel()[select].tolist()


def _writer(run: List[ScalarVariableSpec], start: int, kind: type) -> Callable[[Any, Sequence[Any]], None]:
    """A function assigning ``values[start:start + len(run)]`` to `run` (elements of one declared
    variable) of a slave, in place for arrays."""
    first = run[0]
    base, stop = first.base, start + len(run)
    if first.flat is None:
        return lambda slave, values: setattr(slave, base, kind(values[stop - 1]))
    select = _selector([spec.flat for spec in run])
    if len(first.index) == 1:
        def write(slave, values):
            getattr(slave, base)[select] = values[start:stop]
    else:
        def write(slave, values):
            getattr(slave, base).flat[select] = values[start:stop]
    return write


class _WritePlan(NamedTuple):
    """What setting one list of value references needs (see `FlexarmSlave._write_plan`)."""

    specs: Tuple[ScalarVariableSpec, ...]
    fixed: Optional[ScalarVariableSpec]
    lows: Tuple[float, ...]
    highs: Tuple[float, ...]
    writers: Tuple[Callable[[Any, Sequence[Any]], None], ...]


def _finite_within(values: Sequence[Any], lows: Sequence[float], highs: Sequence[float]) -> bool:
    """Whether every value is a finite number inside its bounds: the quick test of Real values
    (`FlexarmSlave._problem`, the complete one, also says why not)."""
    try:
        for value, low, high in zip(values, lows, highs):
            if not low <= value <= high or value - value != 0.0:
                return False
    except TypeError:
        return False
    return True


def _encode_state_value(value: Any) -> Any:
    """JSON form of the values json cannot write itself: numpy arrays (tagged, with dtype and shape)
    and numpy scalars."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot save {type(value).__name__} {value!r} in an FMU state")


def _decode_state_value(item: Dict[str, Any]) -> Any:
    if "__ndarray__" in item:
        return np.array(item["__ndarray__"], dtype=item["dtype"]).reshape(item["shape"])
    return item


def generation_time() -> str:
    """UTC build time; SOURCE_DATE_EPOCH, when set, makes it reproducible."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    moment = (datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc) if epoch
              else datetime.datetime.now(datetime.timezone.utc))
    return moment.strftime("%Y-%m-%dT%H:%M:%SZ")
