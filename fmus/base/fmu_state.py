"""FMU state (``fmi2GetFMUstate``, ``fmi2SetFMUstate`` and the serialization functions) as a flat binary snapshot.

pythonfmu 0.7.0's binary implements them by calling ``_get_fmu_state()`` on the instance (the
returned Python object is the ``fmi2FMUstate``, freed by ``fmi2FreeFMUstate``),
``_set_fmu_state(state)``, and the class methods ``_fmu_state_to_bytes(state)`` /
``_fmu_state_from_bytes(data)``. Here the state object is already its serialized form: bytes that
later changes of the instance cannot alter, so serialization is the identity. A snapshot holds the
Real variables (the raw bytes of the slave's buffer, :mod:`.storage`: an exact round trip), the
Integer and Boolean variables, the time, the FMI state, the warnings already given and the slave's
internal state: the arrays it keeps in the buffer (``FlexarmSlave.declare_internal``) and the named
float64 arrays ``FlexarmSlave.internal_state`` returns. Layout, little-endian:

========================  ======================================================================
header                    magic ``FLEXARM\\0``, format version (`FORMAT_VERSION`), CRC-32 of every
                          byte after the first 16, total length, layout digest (16 bytes: model
                          name, the buffer's layout, every declared variable's name, type and
                          shape), FMI state
                          code, whether there is a stop time, time, start time, stop time, and
                          the lengths of the parts below
model name                UTF-8
Real values               float64, the slave's buffer: the Real variables in declaration order
                          and the internal arrays the slave keeps there
Integer/Boolean values    int64, the Integer and Boolean variables in declaration order, flattened
warnings                  UTF-8, the keys given to ``warn_once``, one per line
internal state            per array (sorted by name): name length and number of dimensions
                          (`ENTRY`), shape (uint64 each), name, float64 data
========================  ======================================================================

`StateLayout.encode` writes a snapshot, `StateLayout.decode` checks every part of it (length,
checksum, model, layout, state code, each array) before anything is restored, so a state of another
model, another version of the model, a truncated or otherwise corrupt buffer is refused as a
whole (`FmuInputError`).
"""
import hashlib
import math
import struct
import zlib
from typing import Any, Dict, Iterator, List, Mapping, NamedTuple, Optional, Sequence, Set, Tuple

import numpy as np

from .lifecycle import STATES
from .validation import FmuInputError
from .variables import FMI_TYPES, ScalarVariableSpec, declared_shape

MAGIC = b"FLEXARM\0"
#: Version of the snapshot format; 1 was the JSON format of earlier versions, refused since.
FORMAT_VERSION = 2
#: Magic, format version and CRC-32 (of everything after them), then the rest of the header.
PREFIX = struct.Struct("<8sII")
HEADER_REST = struct.Struct("<Q16sBBdddHIIII")
HEADER_SIZE = PREFIX.size + HEADER_REST.size
#: Where the time lies in a snapshot: after the length, the layout digest and two one-byte fields.
TIME_AT = PREFIX.size + struct.calcsize("<Q16sBB")
#: Header of one array of the internal state: length of its name, number of its dimensions.
ENTRY = struct.Struct("<HB")
_INT64 = struct.Struct("<q")


class Snapshot(NamedTuple):
    """A decoded FMU state."""

    state: str
    time: float
    start_time: float
    stop_time: Optional[float]
    reals: np.ndarray
    others: Dict[str, Any]
    warned: Set[str]
    internal: Dict[str, np.ndarray]


#: The integer type of each kind of the Integer and Boolean variables.
_DTYPES = {int: np.int64, bool: np.bool_}


class StateLayout:
    """How the FMU state of one slave is laid out: its model, its Real buffer (`real_layout`: name ->
    (offset, shape), :mod:`.storage`) and its Integer and Boolean variables (from `scalars`)."""

    def __init__(self, model: str, real_layout: Mapping[str, Tuple[int, Tuple[int, ...]]],
                 scalars: Sequence[ScalarVariableSpec]) -> None:
        self.model = model
        self._model_bytes = model.encode("utf-8")
        declared: Dict[str, Tuple[type, List[ScalarVariableSpec]]] = {}
        for spec in scalars:
            declared.setdefault(spec.base, (spec.kind, []))[1].append(spec)
        self.n_reals = sum(math.prod(shape) for _, shape in real_layout.values())
        #: the Integer and Boolean variables: (name, kind, shape, number of elements)
        self.others = [(name, kind, declared_shape(specs), len(specs)) for name, (kind, specs) in declared.items()
                       if kind is not float]
        self.n_others = sum(size for *_, size in self.others)
        self._others_format = struct.Struct(f"<{self.n_others}q")
        #: per Integer and Boolean variable: its offset among the int64 values (bytes) and their format
        self._others_read = [(8 * sum(size for *_, size in self.others[:k]), struct.Struct(f"<{size}q"))
                             for k, (*_, size) in enumerate(self.others)]
        description = repr([sorted(real_layout.items()),
                            [(name, FMI_TYPES[kind], declared_shape(specs)) for name, (kind, specs) in declared.items()]])
        self.digest = hashlib.blake2b(self._model_bytes + b"\0" + description.encode(), digest_size=16).digest()

    # ---------------------------------------------------------------------------------- writing
    def encode(self, state: str, time: float, start_time: float, stop_time: Optional[float], reals: np.ndarray,
               others: Sequence[Any], warned: Set[str], internal: Mapping[str, np.ndarray]) -> bytes:
        """The snapshot of a slave: `others` are the values of the Integer and Boolean variables in the
        order of `self.others`, `internal` the slave's internal state."""
        # the Integer and Boolean values as int64, scalars packed and arrays converted (the same bytes)
        others_bytes = b"".join(_INT64.pack(int(value)) if shape == () else np.asarray(value, dtype="<i8").tobytes()
                                for (_, _, shape, _), value in zip(self.others, others))
        warnings = "\n".join(sorted(warned)).encode("utf-8") if warned else b""
        body = b"".join([self._model_bytes, reals.tobytes(), others_bytes, warnings,
                         *(_encode_entry(name, internal[name]) for name in sorted(internal))])
        header = HEADER_REST.pack(
            HEADER_SIZE + len(body), self.digest, STATES.index(state), stop_time is not None, time, start_time,
            0.0 if stop_time is None else stop_time, len(self._model_bytes), reals.size, self.n_others,
            len(warnings), len(internal))
        return b"".join([PREFIX.pack(MAGIC, FORMAT_VERSION, zlib.crc32(body, zlib.crc32(header))), header, body])

    def positions(self, data: bytes) -> Tuple[int, int, Dict[str, int]]:
        """Where in snapshot `data` (of `encode`) the time, the Real values and the data of each internal
        array lie (byte offsets): what the FMU's loader copies in and out (:mod:`.fast_path`)."""
        *_, warned_length, n_entries = HEADER_REST.unpack_from(data, PREFIX.size)
        reals_at = HEADER_SIZE + len(self._model_bytes)
        entries_at = reals_at + 8 * self.n_reals + self._others_format.size + warned_length
        return TIME_AT, reals_at, {name: at for name, _, at in _entries(data, entries_at, n_entries)}

    # ---------------------------------------------------------------------------------- reading
    def decode(self, data: bytes, function: str = "fmi2SetFMUstate") -> Snapshot:
        """The snapshot in `data`; FmuInputError naming `function` and what is wrong with a state that
        is not one of this model's, of this version, whole and intact."""
        data = bytes(data)

        def refused(why: str) -> FmuInputError:
            return FmuInputError(f"{function}: the state ({len(data)} bytes) {why}")

        if data[:8] != MAGIC:
            raise refused(f"is not a serialized flexarm FMU state of {self.model}")
        if len(data) < HEADER_SIZE:
            raise refused(f"is truncated or too long: shorter than the {HEADER_SIZE}-byte header")
        _, version, checksum = PREFIX.unpack_from(data)
        (length, digest, state_code, has_stop, time, start_time, stop_time, model_length, n_reals, n_others,
         warned_length, n_entries) = HEADER_REST.unpack_from(data, PREFIX.size)
        if version != FORMAT_VERSION:
            raise refused(f"has format version {version}; this {self.model} reads version {FORMAT_VERSION}")
        if length != len(data):
            raise refused(f"is truncated or too long: its header gives {length} bytes")
        if zlib.crc32(memoryview(data)[PREFIX.size:]) != checksum:
            raise refused("is corrupt: its checksum does not match")
        position = HEADER_SIZE + model_length
        if data[HEADER_SIZE:position] != self._model_bytes:
            raise refused(f"is a state of {data[HEADER_SIZE:position].decode('utf-8', 'replace')}, not of "
                          f"{self.model}")
        if digest != self.digest or n_reals != self.n_reals or n_others != self.n_others:
            raise refused(f"was saved by another version of {self.model} (other variables)")
        if state_code >= len(STATES):
            raise refused(f"is corrupt: FMI state code {state_code}")
        others_at = position + 8 * n_reals
        warned_at = others_at + self._others_format.size
        entries_at = warned_at + warned_length
        try:
            if entries_at > len(data):
                raise ValueError("its parts reach past its end")
            reals = np.frombuffer(data, dtype="<f8", count=n_reals, offset=position)
            others = self._others(data, others_at)
            warned = data[warned_at:entries_at].decode("utf-8")
            internal = _decode_entries(data, entries_at, n_entries)
        except (ValueError, struct.error) as error:
            raise refused(f"is corrupt: {error}")
        return Snapshot(STATES[state_code], time, start_time, stop_time if has_stop else None, reals, others,
                        set(warned.split("\n")) if warned else set(), internal)

    def _others(self, data: bytes, position: int) -> Dict[str, Any]:
        """The Integer and Boolean variables from their int64 values at `position` of `data`: Python
        scalars or arrays of their own."""
        restored = {}
        for (name, kind, shape, _), (offset, values) in zip(self.others, self._others_read):
            chunk = values.unpack_from(data, position + offset)
            if shape == ():
                restored[name] = kind(chunk[0])
            else:
                array: np.ndarray = np.array(chunk, dtype=_DTYPES[kind])
                restored[name] = array if len(shape) == 1 else array.reshape(shape)
        return restored


def _encode_entry(name: str, value: Any) -> bytes:
    array = np.asarray(value, dtype="<f8")
    name_bytes = name.encode("utf-8")
    return b"".join([ENTRY.pack(len(name_bytes), array.ndim), struct.pack(f"<{array.ndim}Q", *array.shape),
                     name_bytes, array.tobytes()])


def _entries(data: bytes, position: int, count: int) -> Iterator[Tuple[str, Tuple[int, ...], int]]:
    """The `count` arrays of the internal state from `position` on: name, shape and where the data lie."""
    for _ in range(count):
        name_length, ndim = ENTRY.unpack_from(data, position)
        position += ENTRY.size
        shape = struct.unpack_from(f"<{ndim}Q", data, position)
        position += 8 * ndim
        name = data[position:position + name_length].decode("utf-8")
        position += name_length
        yield name, shape, position
        position += 8 * math.prod(shape)


def _decode_entries(data: bytes, position: int, count: int) -> Dict[str, np.ndarray]:
    """The `count` arrays of the internal state from `position` on, which must end the data."""
    entries = {}
    end = position
    for name, shape, at in _entries(data, position, count):
        size = math.prod(shape)
        if at + 8 * size > len(data):
            raise ValueError(f"{name} reaches past the end")
        entries[name] = np.frombuffer(data, dtype="<f8", count=size, offset=at).reshape(shape).copy()
        end = at + 8 * size
    if end != len(data):
        raise ValueError(f"{len(data) - end} bytes after the last part")
    return entries
