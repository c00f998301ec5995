"""Where the Real variables live: one float64 buffer, their elements one after the other.

Each declared Real variable is a slice of the buffer, in declaration order: an array variable is a
numpy view of its slice (``slave.theta`` is that view; assigning to it copies into it), a scalar one
a slot, read and written as a Python float. The buffer stops growing when the slave is initialized
and never moves afterwards, so the FMU's loader can read and write the values in place (see
:mod:`.fast_path`) and the FMU state copies them in one piece (see :mod:`.fmu_state`).
"""
from typing import Any, Dict, Tuple, cast

import numpy as np


class RealStorage:
    """The buffer of a slave's Real variables, their views (arrays) and slots (scalars)."""

    def __init__(self) -> None:
        self.values = np.zeros(0)
        #: name -> (offset in `values`, shape)
        self.layout: Dict[str, Tuple[int, Tuple[int, ...]]] = {}
        #: the array variables: name -> view of `values`
        self.views: Dict[str, np.ndarray] = {}
        #: the scalar variables: name -> position in `values`
        self.slots: Dict[str, int] = {}
        self._memory: Any = memoryview(cast(Any, self.values))   # indexing it gives Python floats
        self.frozen = False

    def add(self, name: str, initial: Any) -> None:
        """Append variable `name` with its initial value (a Python float for a scalar, else an array);
        the views of all variables are made afresh (the buffer moves while it grows)."""
        if self.frozen:
            raise RuntimeError(f"{name}: variables cannot be declared once the slave is initialized")
        initial = np.asarray(initial, dtype=float)
        self.layout[name] = (self.values.size, initial.shape)
        self.values = np.concatenate([self.values, initial.ravel()])
        self._memory = memoryview(cast(Any, self.values))
        self.views = {n: self.values[offset:offset + int(np.prod(shape))].reshape(shape)
                      for n, (offset, shape) in self.layout.items() if shape != ()}
        self.slots = {n: offset for n, (offset, shape) in self.layout.items() if shape == ()}

    def freeze(self) -> None:
        """From now on the buffer does not move (no variable can be added)."""
        self.frozen = True

    def read(self, slot: int) -> float:
        return self._memory[slot]

    def write(self, slot: int, value: Any) -> None:
        self._memory[slot] = float(value)

    def assign(self, name: str, value: Any) -> None:
        """Copy `value` into array variable `name`; ValueError if its shape differs."""
        view = self.views[name]
        array = np.asarray(value, dtype=float)
        if array.shape != view.shape:
            raise ValueError(f"{name} has shape {view.shape}; a value of shape {array.shape} cannot be assigned")
        view[...] = array

    def address(self, name: str, flat: int = 0) -> int:
        """Memory address of element `flat` (position in C order) of variable `name`."""
        return int(self.values.ctypes.data) + 8 * (self.layout[name][0] + flat)
