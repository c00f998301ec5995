"""Value access of fmi2Get* and fmi2Set*: plans that read or write lists of value references.

Hosts call fmi2Get*/fmi2Set* with the same value-reference lists at every communication step, so
each list is translated once into a plan: runs of consecutive elements of one declared variable,
each read or written by one numpy operation on the variable's array. A plan is built (and its
value references checked) on the first use of a list and kept in a `PlanCache`.
"""
import math
from typing import Any, Callable, Dict, Generic, List, NamedTuple, Optional, Sequence, Tuple, TypeVar

import numpy as np

from .validation import FmuInputError, finite_within, value_problem
from .variables import FMI_TYPES, ScalarVariableSpec

#: Access plans kept per operation and type (hosts reuse a few value-reference lists).
PLAN_CACHE_SIZE = 64

#: Returns the values of a list of value references from a slave, as Python numbers.
Reader = Callable[[Any], List[Any]]
#: Assigns its part of a list of values to a slave.
Writer = Callable[[Any, Sequence[Any]], None]

Plan = TypeVar("Plan")


def scalar(scalars: Sequence[ScalarVariableSpec], vr: int, kind: type) -> ScalarVariableSpec:
    """The variable of value reference `vr`; FmuInputError if there is none or it is not of `kind`."""
    if not 0 <= vr < len(scalars):
        raise FmuInputError(f"value reference {vr} does not exist")
    spec = scalars[vr]
    if spec.kind is not kind:
        raise FmuInputError(f"value reference {vr} ({spec.name}) is a {spec.fmi_type}, not a {FMI_TYPES[kind]}")
    return spec


def read_plan(scalars: Sequence[ScalarVariableSpec], vrs: Sequence[int], kind: type) -> Reader:
    """A function returning the values of `vrs` from a slave: one array operation per run of
    elements of one declared variable (see `_reader`)."""
    specs = [scalar(scalars, vr, kind) for vr in vrs]
    readers = [_reader(run, kind, sum(spec.base == run[0].base for spec in scalars)) for _, run in _runs(specs)]
    if len(readers) == 1:
        return readers[0]

    def read(slave: Any) -> List[Any]:
        values: List[Any] = []
        for reader in readers:
            values += reader(slave)
        return values
    return read


class WritePlan(NamedTuple):
    """What setting one list of value references needs: its variables, the first fixed parameter
    among them, the bounds of each and the writers of its runs."""

    kind: type
    specs: Tuple[ScalarVariableSpec, ...]
    fixed: Optional[ScalarVariableSpec]
    lows: Tuple[float, ...]
    highs: Tuple[float, ...]
    writers: Tuple[Writer, ...]

    def check(self, values: Sequence[Any]) -> None:
        """FmuInputError naming the first variable whose value in `values` is not legal (see
        `validation.value_problem`); Real values inside their bounds pass a quicker test."""
        if self.kind is float and finite_within(values, self.lows, self.highs):
            return
        for spec, value in zip(self.specs, values):
            problem = value_problem(spec.kind, spec.minimum, spec.maximum, value)
            if problem:
                raise FmuInputError(f"{spec.name} = {value!r} rejected: {problem}")

    def write(self, slave: Any, values: Sequence[Any]) -> None:
        for writer in self.writers:
            writer(slave, values)


def write_plan(scalars: Sequence[ScalarVariableSpec], vrs: Sequence[int], kind: type) -> WritePlan:
    """What setting `vrs` needs: the checks that do not depend on the values or the state done now
    (FmuInputError for a variable that cannot be set), the others prepared."""
    specs = tuple(scalar(scalars, vr, kind) for vr in vrs)
    for spec in specs:
        if spec.causality not in ("parameter", "input"):
            raise FmuInputError(f"{spec.name} is a {spec.causality} and cannot be set")
    fixed = next((spec for spec in specs if spec.causality == "parameter" and spec.variability == "fixed"), None)
    return WritePlan(
        kind=kind, specs=specs, fixed=fixed,
        lows=tuple(-math.inf if spec.minimum is None else float(spec.minimum) for spec in specs),
        highs=tuple(math.inf if spec.maximum is None else float(spec.maximum) for spec in specs),
        writers=tuple(_writer(run, start, kind) for start, run in _runs(list(specs))))


class PlanCache(Generic[Plan]):
    """The plans of one operation (read or write) of a slave, per type and value-reference list,
    made by `build(scalars, vrs, kind)` on first use; at most PLAN_CACHE_SIZE per type are kept."""

    def __init__(self, scalars: Sequence[ScalarVariableSpec],
                 build: Callable[[Sequence[ScalarVariableSpec], Sequence[int], type], Plan]) -> None:
        self._scalars, self._build = scalars, build
        self._plans: Dict[type, Dict[Tuple[int, ...], Plan]] = {kind: {} for kind in FMI_TYPES}

    def get(self, vrs: Sequence[int], kind: type) -> Plan:
        cache = self._plans[kind]
        key = tuple(vrs)
        plan = cache.get(key)
        if plan is None:
            plan = self._build(self._scalars, key, kind)
            if len(cache) >= PLAN_CACHE_SIZE:
                cache.clear()
            cache[key] = plan
        return plan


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


def _flats(run: List[ScalarVariableSpec]) -> List[int]:
    """Positions of the elements of `run` (of one declared array) in the flattened array."""
    return [spec.flat for spec in run if spec.flat is not None]


def _reader(run: List[ScalarVariableSpec], kind: type, size: int) -> Reader:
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
    flats = _flats(run)
    vector = len(first.index) == 1
    if flats == list(range(size)):
        if vector:
            return lambda slave: getattr(slave, base).tolist()
        return lambda slave: getattr(slave, base).ravel().tolist()
    select = _selector(flats)
    if vector:
        return lambda slave: getattr(slave, base)[select].tolist()
    return lambda slave: getattr(slave, base).ravel()[select].tolist()


def _writer(run: List[ScalarVariableSpec], start: int, kind: type) -> Writer:
    """A function assigning ``values[start:start + len(run)]`` to `run` (elements of one declared
    variable) of a slave, in place for arrays."""
    first = run[0]
    base, stop = first.base, start + len(run)
    if first.flat is None:
        return lambda slave, values: setattr(slave, base, kind(values[stop - 1]))
    select = _selector(_flats(run))
    if len(first.index) == 1:
        def write(slave: Any, values: Sequence[Any]) -> None:
            getattr(slave, base)[select] = values[start:stop]
    else:
        def write(slave: Any, values: Sequence[Any]) -> None:
            getattr(slave, base).flat[select] = values[start:stop]
    return write
