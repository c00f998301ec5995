"""FMU state (``fmi2GetFMUstate``, ``fmi2SetFMUstate`` and the serialization functions) as bytes.

pythonfmu 0.7.0's binary implements them by calling ``_get_fmu_state()`` on the instance (the
returned Python object is the ``fmi2FMUstate``, freed by ``fmi2FreeFMUstate``),
``_set_fmu_state(state)``, and the class methods ``_fmu_state_to_bytes(state)`` /
``_fmu_state_from_bytes(data)``. Here the state object is already its serialized form, JSON bytes
in which floats are written with ``repr`` (exact round trip): a snapshot that later changes of the
instance cannot alter, and serialization is the identity. A snapshot holds every declared
variable, the time, the FMI state, the warnings already given and the slave's internal state
(``FlexarmSlave.internal_state``); `encode` writes it, `decode` checks and reads it back.
"""
import json
from typing import Any, Collection, Dict

import numpy as np

from .lifecycle import STATES
from .validation import FmuInputError

#: Version tag of the serialized FMU state; a state of another format or model is refused.
STATE_FORMAT = "flexarm-fmu-state/1"


def encode(model: str, snapshot: Dict[str, Any]) -> bytes:
    """The serialized state of a slave of `model`: `snapshot` (with keys state, time, start_time,
    stop_time, warned, variables, internal) tagged with the format and model."""
    tagged = dict(snapshot, format=STATE_FORMAT, model=model)
    return json.dumps(tagged, default=_encode_value, sort_keys=True).encode("utf-8")


def decode(model: str, state: bytes, declared: Collection[str]) -> Dict[str, Any]:
    """The snapshot `encode` wrote for `model` with variables `declared` (arrays as numpy arrays);
    FmuInputError for a foreign, corrupt or outdated state."""
    try:
        snapshot = json.loads(bytes(state).decode("utf-8"), object_hook=_decode_value)
    except (TypeError, ValueError) as error:
        raise FmuInputError(f"fmi2SetFMUstate: the state is not a serialized {model} state ({error})")
    if not isinstance(snapshot, dict) or snapshot.get("format") != STATE_FORMAT or snapshot.get("model") != model:
        raise FmuInputError(f"fmi2SetFMUstate: the state is not a {STATE_FORMAT} state of {model}")
    if set(snapshot["variables"]) != set(declared) or snapshot["state"] not in STATES:
        raise FmuInputError(f"fmi2SetFMUstate: the state was saved by another version of {model}")
    return snapshot


def restored_value(name: str, value: Any, current: Any, kind: type) -> Any:
    """`value` of a snapshot as the type and shape of declared variable `name` (now `current`, of
    `kind`); FmuInputError if an array's shape differs."""
    if isinstance(current, np.ndarray):
        restored = np.asarray(value, dtype=current.dtype)
        if restored.shape != current.shape:
            raise FmuInputError(f"fmi2SetFMUstate: {name} has shape {restored.shape}, not {current.shape}")
        return restored.copy()
    return kind(value)


def _encode_value(value: Any) -> Any:
    """JSON form of the values json cannot write itself: numpy arrays (tagged, with dtype and shape)
    and numpy scalars."""
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot save {type(value).__name__} {value!r} in an FMU state")


def _decode_value(item: Dict[str, Any]) -> Any:
    if "__ndarray__" in item:
        return np.array(item["__ndarray__"], dtype=item["dtype"]).reshape(item["shape"])
    return item
