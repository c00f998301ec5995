"""What every slave of the project shares: `FlexarmSlave` on top of pythonfmu's `Fmi2Slave`.

`FlexarmSlave` adds what pythonfmu leaves to each model, one module per responsibility:

* :mod:`.variables`: array-valued variables declared in one call, exposed as FMI scalar variables
  with structured names (``tau[1]``, ``delta[2,4]``), each with unit, description and bounds;
* :mod:`.units`: SI base unit exponents and degree display units of the unit strings;
* :mod:`.validation`: the checks of every value a host sets (finite, inside [min, max], integral
  for Integer variables) and `FmuInputError`, the caller's mistake;
* :mod:`.access`: fmi2Get*/fmi2Set* as plans kept per value-reference list;
* :mod:`.lifecycle`: the FMI 2.0 co-simulation state machine and the checks of ``fmi2DoStep``;
* :mod:`.storage`: the Real variables in one float64 buffer (views and slots of it);
* :mod:`.fmu_state`: the FMU state as a flat binary snapshot (get, set, serialize);
* :mod:`.fast_path`: the block the slave shares with the FMU's loader, which answers the calls of a
  communication step from the buffer without Python;
* :mod:`.model_description`: the complete modelDescription.xml;
* :mod:`.about`: version, author, license and build time of the FMUs;
* :mod:`.slave`: `FlexarmSlave` itself, the FMI entry points.

Every FMU carries this package in its renamed copy of ``fmus``, so it imports relatively only.
"""
from .lifecycle import INITIALIZATION, INSTANTIATED, STEPPING, TERMINATED
from .slave import FlexarmSlave
from .validation import FmuInputError

__all__ = ["FlexarmSlave", "FmuInputError", "INSTANTIATED", "INITIALIZATION", "STEPPING", "TERMINATED"]
