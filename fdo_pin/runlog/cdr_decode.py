"""Bulk decoding of the fixed-layout CDR messages of :mod:`fdo_pin.runlog.cdr`, exact float64.

Every message of one topic has the same layout (same joint names, same array widths), so the first
message is parsed field by field to find where the stamp and the float64 arrays sit, and all N
messages are then read at once as an (N, message length) byte array. A topic whose messages differ
in length or in their constant part (names, labels) is refused.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..errors import FdoPinError

_CDR_LITTLE_ENDIAN = (b"\x00\x01", b"\x00\x03")  # CDR_LE, PL_CDR_LE
_HEADER_BYTES = 4
_NS_PER_S = 1_000_000_000


class _Cursor:
    """Reads one CDR message; alignment is relative to the byte after the encapsulation header."""

    def __init__(self, message: bytes, source: object) -> None:
        if len(message) < _HEADER_BYTES or message[:2] not in _CDR_LITTLE_ENDIAN:
            raise FdoPinError(source, "message is not little-endian CDR")
        self.message, self.source, self.offset = message, source, _HEADER_BYTES

    def align(self, size: int) -> None:
        self.offset += -(self.offset - _HEADER_BYTES) % size

    def take(self, size: int) -> int:
        """Skip ``size`` bytes; return where they start."""
        start = self.offset
        self.offset += size
        if self.offset > len(self.message):
            raise FdoPinError(self.source, "message is shorter than its layout")
        return start

    def uint32(self) -> int:
        self.align(4)
        return struct.unpack_from("<I", self.message, self.take(4))[0]

    def string(self) -> str:
        length = self.uint32()
        start = self.take(length)
        return self.message[start : start + max(0, length - 1)].decode("utf-8")

    def float64_sequence(self) -> tuple[int, int]:
        """(offset of the first value, count)."""
        count = self.uint32()
        if count:
            self.align(8)
        return self.take(8 * count), count


def _message_rows(messages: list[bytes], source: object) -> np.ndarray:
    """All N messages as one (N, length) uint8 array; refuses messages of different lengths."""
    length = len(messages[0])
    if any(len(message) != length for message in messages):
        raise FdoPinError(source, "messages differ in layout (length)")
    return np.frombuffer(b"".join(messages), dtype=np.uint8).reshape(len(messages), length)


def _floats(rows: np.ndarray, offset: int, count: int) -> np.ndarray:
    block = np.ascontiguousarray(rows[:, offset : offset + 8 * count])
    return block.view("<f8").astype(np.float64).reshape(rows.shape[0], count)


def _check_constant(rows: np.ndarray, varying: list[tuple[int, int]], source: object) -> None:
    """Refuse a topic whose bytes outside the ``varying`` (offset, size) slots change between messages."""
    mask = np.ones(rows.shape[1], dtype=bool)
    for offset, size in varying:
        mask[offset : offset + size] = False
    constant = rows[:, mask]
    if not np.array_equal(constant, np.broadcast_to(constant[0], constant.shape)):
        raise FdoPinError(source, "messages differ in layout (names or labels change)")


@dataclass(frozen=True)
class JointStates:
    """Decoded ``sensor_msgs/msg/JointState`` messages."""

    stamps_ns: np.ndarray  # (N,) int64, header stamp
    names: list[str]
    position: np.ndarray  # (N, n)
    velocity: np.ndarray  # (N, n) or (N, 0)
    effort: np.ndarray  # (N, n) or (N, 0)


def decode_joint_states(messages: list[bytes], source: object) -> JointStates:
    """Decode N JointState messages of one layout (stamps, names, position, velocity, effort)."""
    cursor = _Cursor(messages[0], source)
    cursor.align(4)
    stamp_offset = cursor.take(8)  # builtin_interfaces/Time: int32 sec, uint32 nanosec
    cursor.string()  # frame_id
    names = [cursor.string() for _ in range(cursor.uint32())]
    fields = [cursor.float64_sequence() for _ in range(3)]  # position, velocity, effort
    rows = _message_rows(messages, source)
    _check_constant(rows, [(stamp_offset, 8)] + [(offset, 8 * count) for offset, count in fields], source)
    time = np.ascontiguousarray(rows[:, stamp_offset : stamp_offset + 8]).view("<u4").reshape(-1, 2)
    stamps = time[:, 0].view("<i4").astype(np.int64) * _NS_PER_S + time[:, 1].astype(np.int64)
    position, velocity, effort = (_floats(rows, offset, count) for offset, count in fields)
    return JointStates(stamps, names, position, velocity, effort)


@dataclass(frozen=True)
class Float64Arrays:
    """Decoded one-dimensional ``std_msgs/msg/Float64MultiArray`` messages."""

    label: str  # layout.dim[0].label
    values: np.ndarray  # (N, n): row k = message k's data


def decode_float64_arrays(messages: list[bytes], source: object) -> Float64Arrays:
    """Decode N Float64MultiArray messages of one layout: one dimension of size n (its stride n, no
    ``data_offset``) and n values each. Any other layout is refused."""
    cursor = _Cursor(messages[0], source)
    if cursor.uint32() != 1:
        raise FdoPinError(source, "message is not a one-dimensional Float64MultiArray")
    label = cursor.string()
    size, stride, data_offset = cursor.uint32(), cursor.uint32(), cursor.uint32()
    offset, count = cursor.float64_sequence()
    if not size == stride == count or data_offset != 0:
        raise FdoPinError(source, f"layout (size {size}, stride {stride}, data_offset {data_offset}) does not "
                                  f"describe its {count} values")
    rows = _message_rows(messages, source)
    _check_constant(rows, [(offset, 8 * count)], source)
    return Float64Arrays(label, _floats(rows, offset, count))
