"""`Fmi3Slave`: the FMI 3.0 co-simulation entry points of a `FlexarmSlave` model, for pythonfmu3's binary.

One model, two wrappers: an FMU's slave class is ``class FlexibleArm(Fmi3Slave, FlexibleArm)`` in the
FMI 3.0 FMU and the model class itself in the FMI 2.0 one (pythonfmu3's binary finds the class by
the word ``Fmi3Slave`` among the bases of its ``class`` line). Everything the model does, its
checks, state machine, FMU state and native code, is `FlexarmSlave`'s; this class only translates:

* value references: FMI 3.0 passes a whole array variable per value reference (:mod:`.fmi3_variables`),
  so each one becomes the FMI 2.0 value references of its elements, in row-major order, and
  ``fmi3GetFloat64``/``fmi3SetFloat64`` read and write those through the slave's access plans,
  with the same checks (a bad value names the element, e.g. ``tau[2] = nan rejected``); value
  reference 0 is ``time``, which can be read, not set;
* the start time: pythonfmu3's binary drops the arguments of ``fmi3EnterInitializationMode``;
  the FMU's loader (``fmus/loader/flexarm_loader3.c``) writes the start time into the slave's time
  in the block the slave shares with it before it forwards the call (without the loader the start
  time is 0);
* messages: pythonfmu3's log record (with its ``debug`` flag), FMI 3.0 function names, and no
  printf escaping (FMI 3.0's logger takes the message as it is).

The stop time and tolerance of ``fmi3EnterInitializationMode`` are not used (the models need
neither). ``fmi3DoStep`` is the model's step: fmi3OK, or fmi3Discard when the model refuses or
diverges (pythonfmu3's binary then reports the step's start as lastSuccessfulTime); a model that
stops inside the step where the host allowed early return (`early_return_allowed`) reports the time
it reached to the loader, which returns it as lastSuccessfulTime with earlyReturn
(:mod:`.fmi3_early_return`).
"""
from typing import Any, Dict, List, Optional, Sequence, Union

from pythonfmu3.logmsg import LogMsg

from .fmi3_early_return import EarlyReturn, LoaderEarlyReturn
from .fmi3_model_description import fmi3_model_description
from .fmi3_variables import TIME_VR, Fmi3Variable, fmi3_variables
from .slave import FlexarmSlave
from .validation import FmuInputError

#: The kind of the values of each FMI 3.0 type the entry points are called for (no variable of the
#: models is an Int64: those calls are refused by `Fmi3Slave._variable`).
_KINDS: Dict[str, type] = {"Float64": float, "Int32": int, "Int64": int, "Boolean": bool, "String": str}


class Fmi3Slave(FlexarmSlave):
    """The FMI 3.0 wrapper of a model: place it before the model class among the bases."""

    api = "fmi3"
    log_is_format = False
    binary_platform = "x86_64-linux"

    def early_return_allowed(self) -> bool:
        return self._early_return_loader().allowed()

    def _early_return_loader(self) -> LoaderEarlyReturn:
        loader = self.__dict__.get("_early_return")
        if loader is None:
            resources = self.resources if self._inside_fmu_binary else None
            loader = self.__dict__["_early_return"] = LoaderEarlyReturn(resources, type(self).__name__,
                                                                        self.binary_platform)
        return loader

    def do_step(self, current_time: float, step_size: float) -> Union[bool, EarlyReturn]:
        result = super().do_step(current_time, step_size)
        if isinstance(result, EarlyReturn):
            self._early_return_loader().report(result.time)
        return result

    def _fmi3_variables(self) -> Dict[int, Fmi3Variable]:
        """The FMI 3.0 variables by value reference (made on first use: all are declared by then)."""
        table = self.__dict__.get("_fmi3_table")
        if table is None:
            table = {variable.vr: variable for variable in fmi3_variables(self.scalar_variables)}
            self.__dict__["_fmi3_table"] = table
        return table

    def _variable(self, vr: int, type_name: str) -> Fmi3Variable:
        """The variable of value reference `vr`; FmuInputError if there is none or it is not of `type_name`."""
        variable = self._fmi3_variables().get(vr)
        if variable is None:
            raise FmuInputError(f"value reference {vr} does not exist")
        if variable.fmi_type != type_name:
            raise FmuInputError(f"value reference {vr} ({variable.name}) is a {variable.fmi_type}, not a {type_name}")
        return variable

    def _size(self, vr: int) -> int:
        """Number of values of `vr` (1 for time and for a reference that does not exist)."""
        variable = self._fmi3_variables().get(vr)
        return 1 if variable is None else len(variable.elements)

    def _fmi3_get(self, vrs: Sequence[int], type_name: str) -> List[Any]:
        def call() -> List[Any]:
            values: List[Any] = []
            positions: List[int] = []
            for vr in vrs:
                if vr == TIME_VR and type_name == "Float64":
                    values += self._read(positions, float) if positions else []
                    values.append(self.time)
                    positions = []
                else:
                    positions += self._variable(vr, type_name).elements
            return values + (self._read(positions, _KINDS[type_name]) if positions else [])
        kind = _KINDS[type_name]
        return self._contained(call, lambda: [kind(0)] * sum(self._size(vr) for vr in vrs))

    def _fmi3_set(self, vrs: Sequence[int], values: Sequence[Any], type_name: str) -> None:
        def call() -> None:
            if TIME_VR in vrs:
                raise FmuInputError("time is the independent variable and cannot be set")
            positions = [p for vr in vrs for p in self._variable(vr, type_name).elements]
            if len(values) != len(positions):
                raise FmuInputError(f"{len(values)} values given for the {len(positions)} elements of value "
                                    f"references {list(vrs)}")
            self._write(positions, values, _KINDS[type_name])
        return self._contained(call, lambda: None)

    def get_float64(self, vrs: List[int]) -> List[float]:
        return self._fmi3_get(vrs, "Float64")

    def get_int32(self, vrs: List[int]) -> List[int]:
        return self._fmi3_get(vrs, "Int32")

    def get_int64(self, vrs: List[int]) -> List[int]:
        return self._fmi3_get(vrs, "Int64")

    def get_boolean(self, vrs: List[int]) -> List[bool]:
        return self._fmi3_get(vrs, "Boolean")

    def get_string(self, vrs: List[int]) -> List[str]:
        return self._fmi3_get(vrs, "String")

    def set_float64(self, vrs: List[int], values: List[float]) -> None:
        return self._fmi3_set(vrs, values, "Float64")

    def set_int32(self, vrs: List[int], values: List[int]) -> None:
        return self._fmi3_set(vrs, values, "Int32")

    def set_int64(self, vrs: List[int], values: List[int]) -> None:
        return self._fmi3_set(vrs, values, "Int64")

    def set_boolean(self, vrs: List[int], values: List[bool]) -> None:
        return self._fmi3_set(vrs, values, "Boolean")

    def set_string(self, vrs: List[int], values: List[str]) -> None:
        return self._fmi3_set(vrs, values, "String")

    def enter_initialization_mode(self) -> None:
        """fmi3EnterInitializationMode: the experiment starts at the slave's time (see the module docstring)."""
        def call() -> None:
            self._setup_experiment(self.time, None)
            self._enter_initialization_mode()
        return self._contained(call, lambda: None)

    def log(self, msg: str, status: Any = 0, category: Optional[str] = None, debug: Any = None) -> None:
        """Queue a message as pythonfmu3's binary reads it (a record with a ``debug`` flag)."""
        super().log(msg, status, category)
        record = self.log_queue[-1]
        self.log_queue[-1] = LogMsg(record.status, record.category, record.msg, False)

    def to_xml(self, model_options: Optional[Dict[str, str]] = None) -> Any:
        """The complete FMI 3.0 modelDescription (see :mod:`.fmi3_model_description`)."""
        return fmi3_model_description(type(self).__name__, self.description, self.scalar_variables,
                                      self.start_values(), self.log_categories, self.default_experiment,
                                      self.might_return_early)
