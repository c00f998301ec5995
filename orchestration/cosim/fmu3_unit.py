"""One FMI 3.0 co-simulation FMU instance, loaded with fmpy's FMU3Slave, as the master drives an FMI 2.0 one.

`Fmu3Unit` is an `FmuUnit` for an FMU whose description was split into elements
(`fmi3_elements.ElementView`): the master names and passes scalars (``tau[1]``), the FMU takes
whole arrays. Setting elements therefore goes through an image of every settable array (its start
values at first, then whatever was set): the elements given are written into it and the arrays they
belong to are set whole with one fmi3SetFloat64. Getting elements gets their arrays with one
fmi3GetFloat64 and picks the elements. The step loop's functions (`io_functions`) have the
signature of fmpy's fmi2SetReal, fmi2GetReal and fmi2DoStep on element value references, each list
of them translated once (hosts reuse a few lists), so the master's loop is the same for both
versions. An FMI call above fmi3Warning raises fmpy's FMICallException, as in FMI 2.0.

Early return: a unit made with ``early_return=True`` instantiates its FMU with
``earlyReturnAllowed = fmi3True``; an fmi3DoStep that returns with ``earlyReturn = fmi3True`` stopped
inside the step at lastSuccessfulTime (the plant does so where the arm diverges, and asks to end
the run), which the step function raises as `EarlyReturned`, an FMICallException with the status of
a discard, so the masters end the run as they end it on fmi3Discard, at that time.

`make_unit` gives the unit class of a description's FMI version.
"""
from __future__ import annotations

import ctypes
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Discard, fmi3Float64
from fmpy.model_description import ModelDescription, ModelVariable

from .fmi3_elements import ElementView, start_images
from .fmu_unit import FmuUnit

#: fmpy's getter and setter name of each element type.
_ACCESS = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


class EarlyReturned(FMICallException):
    """fmi3DoStep returned with earlyReturn = fmi3True: the FMU stopped inside the step at `time`."""

    def __init__(self, time: float, terminate: bool):
        super().__init__("fmi3DoStep", fmi3Discard)
        self.time, self.terminate = time, terminate

    def __str__(self) -> str:
        asks = " and asked to end the simulation" if self.terminate else ""
        return f"fmi3DoStep returned early at t = {self.time:.9g} s{asks}"


def make_unit(name: str, path, description: ModelDescription, early_return: bool = False) -> FmuUnit:
    """The unit of one instance of the FMU at `path`: `Fmu3Unit` for an FMI 3.0 description (allowing
    early return from fmi3DoStep if `early_return`), else `FmuUnit`."""
    if isinstance(description, ElementView):
        return Fmu3Unit(name, path, description, early_return)
    return FmuUnit(name, path, description)


class Fmu3Unit(FmuUnit):
    """One instance of an FMI 3.0 FMU file (see the module docstring)."""

    api = "fmi3"

    def __init__(self, name: str, path, description: ElementView, early_return: bool = False):
        super().__init__(name, path, description)
        self.view = description
        self.early_return = early_return   # earlyReturnAllowed of fmi3InstantiateCoSimulation
        self.fmu3: Optional[FMU3Slave] = None
        #: the current values of every settable array: value reference -> values
        self._images: Dict[int, List[Any]] = start_images(description)
        self._plans: Dict[Tuple[str, int], Any] = {}

    def _on_log3(self, environment, status: int, category: bytes, message: bytes) -> None:
        self._on_log(environment, b"", status, category, message)

    def instantiate(self) -> None:
        """Extract the FMU, load its binary and call fmi3InstantiateCoSimulation (logging on,
        earlyReturnAllowed = `early_return`)."""
        md = self.description
        self._unzip_dir = fmpy.extract(self.path)
        self.fmu3 = FMU3Slave(guid=md.guid, unzipDirectory=self._unzip_dir,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.name)
        self.fmu3.instantiate(loggingOn=True, earlyReturnAllowed=self.early_return, logMessage=self._on_log3)

    @property
    def slave3(self) -> FMU3Slave:
        assert self.fmu3 is not None, f"{self.name} is used before it is instantiated"
        return self.fmu3

    def set_values(self, values: Sequence[Tuple[ModelVariable, Any]]) -> None:
        """Set start values: each into its array's image, then every array touched, whole."""
        touched: Dict[int, str] = {}
        for variable, value in values:
            element = self.view.elements[variable.valueReference]
            self._images[element.vr][element.position] = value
            touched[element.vr] = variable.type
        for vr, kind in touched.items():
            type_name = _ACCESS[kind]
            setter = getattr(self.slave3, f"set{type_name}")
            self.call(f"fmi3Set{type_name} of {self.view.arrays[vr].name}", setter, [vr], self._images[vr])

    def initialize(self, start_time: float, stop_time: Optional[float]) -> None:
        """fmi3EnterInitializationMode (start and stop time; None: no stop time), fmi3ExitInitializationMode."""
        self.call("fmi3EnterInitializationMode", self.slave3.enterInitializationMode, startTime=start_time,
                  stopTime=stop_time)
        self.call("fmi3ExitInitializationMode", self.slave3.exitInitializationMode)
        self._initialized = True

    def read_real(self, variable: ModelVariable) -> float:
        element = self.view.elements[variable.valueReference]
        values = self.call(f"fmi3GetFloat64 of {variable.name}", self.slave3.getFloat64, [element.vr], element.size)
        return values[element.position]

    def save_state(self, time: float):
        return self.call("fmi3GetFMUState", self.slave3.getFMUState, time=time)

    def restore_state(self, state, time: float) -> None:
        self.call("fmi3SetFMUState", self.slave3.setFMUState, state, time=time)

    def free_state(self, state) -> None:
        self.call("fmi3FreeFMUState", self.slave3.freeFMUState, state)

    # -- the step loop's functions ----------------------------------------------------------------

    def _plan(self, what: str, vrs, n: int, make: Callable[[List[int]], Any]) -> Any:
        """The plan of `what` (``get``, ``set``) for the element list `vrs`, made once per list object."""
        key = (what, ctypes.addressof(vrs) if isinstance(vrs, ctypes.Array) else id(vrs))
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = make([vrs[i] for i in range(n)])
        return plan

    def _set_plan(self, element_vrs: List[int]):
        elements = [self.view.elements[vr] for vr in element_vrs]
        arrays = list(dict.fromkeys(element.vr for element in elements))
        total = sum(len(self._images[vr]) for vr in arrays)
        return (elements, arrays, (ctypes.c_uint32 * len(arrays))(*arrays), (fmi3Float64 * total)(), total)

    def _get_plan(self, element_vrs: List[int]):
        elements = [self.view.elements[vr] for vr in element_vrs]
        arrays = list(dict.fromkeys(element.vr for element in elements))
        sizes = {element.vr: element.size for element in elements}
        offsets, total = {}, 0
        for vr in arrays:
            offsets[vr] = total
            total += sizes[vr]
        picks = [offsets[element.vr] + element.position for element in elements]
        return ((ctypes.c_uint32 * len(arrays))(*arrays), len(arrays), (fmi3Float64 * total)(), total, picks)

    def io_functions(self):
        """The instance and functions with the signatures of fmpy's fmi2SetReal, fmi2GetReal and
        fmi2DoStep on element value references (see the module docstring)."""
        fmu = self.slave3
        set_float64, get_float64, do_step = fmu.fmi3SetFloat64, fmu.fmi3GetFloat64, fmu.fmi3DoStep
        images = self._images
        event, terminate, early = fmi3Boolean(), fmi3Boolean(), fmi3Boolean()
        last = fmi3Float64()
        refs = (ctypes.byref(event), ctypes.byref(terminate), ctypes.byref(early), ctypes.byref(last))

        def set_real(component, vrs, n, values) -> None:
            elements, arrays, array_vrs, buffer, total = self._plan("set", vrs, n, self._set_plan)
            for i, element in enumerate(elements):
                images[element.vr][element.position] = values[i]
            position = 0
            for vr in arrays:
                image = images[vr]
                buffer[position:position + len(image)] = image
                position += len(image)
            set_float64(component, array_vrs, len(arrays), buffer, total)

        def get_real(component, vrs, n, out) -> None:
            array_vrs, n_arrays, buffer, total, picks = self._plan("get", vrs, n, self._get_plan)
            get_float64(component, array_vrs, n_arrays, buffer, total)
            for i, position in enumerate(picks):
                out[i] = buffer[position]

        def step(component, t: float, h: float, no_earlier_state: Union[int, bool]) -> None:
            do_step(component, t, h, fmi3Boolean(bool(no_earlier_state)), *refs)
            if early.value:
                raise EarlyReturned(last.value, bool(terminate.value))

        return fmu.component, set_real, get_real, step

    def bound_real_io(self, set_vr, set_values, get_vr, get_values) -> Tuple[Callable[[], None], Callable[[], None]]:
        """`FmuUnit.bound_real_io` with the set and get functions of `io_functions`."""
        component, set_real, get_real, _ = self.io_functions()
        n_set, n_get = len(set_vr), len(get_vr)
        return (lambda: set_real(component, set_vr, n_set, set_values),
                lambda: get_real(component, get_vr, n_get, get_values))

    def _loaded(self) -> Any:
        return self.fmu3

    def _forget_instance(self) -> None:
        self.fmu3 = None
