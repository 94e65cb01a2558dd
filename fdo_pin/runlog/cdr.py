"""Bulk little-endian CDR encoding of ROS 2 messages for MCAP run logs.

A simulation run (1 kHz loop, 10 s -> 10,000 steps) is logged as ROS 2 messages so
that rerun (``rerun mcap convert``), Foxglove and ROS 2 tools read it. The messages
here have a fixed layout once the joint names (or array width) are fixed, so each
batch is encoded as one ``uint8`` array of ``N x message_length`` bytes: the constant
parts (encapsulation header, frame id, names, sequence lengths, padding) come from a
template built once, and only the stamp and float64 slots are filled with numpy.

The bytes are identical to those of mcap-ros2-support's encoder
(``mcap_ros2._dynamic.serialize_dynamic``) for the schemas below, which are the
ROS 2 ``ros2msg`` definitions with their dependencies concatenated the way rosbag2
writes them (a line of 80 ``=`` then ``MSG: pkg/Type`` before each dependency).

CDR alignment is relative to the payload start, i.e. to the byte after the 4-byte
encapsulation header; a float64 sequence is padded to 8 only when it is non-empty.

Its cost against mcap-ros2-support's per-message encoder is measured by ``python benchmarks/cdr.py``
(docs/benchmarks.md, *Logging cost*, has the table).
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import numpy.typing as npt

from fdo_pin.errors import FdoPinError

JOINT_STATE_SCHEMA_NAME = "sensor_msgs/msg/JointState"
STRING_SCHEMA_NAME = "std_msgs/msg/String"
TF_MESSAGE_SCHEMA_NAME = "tf2_msgs/msg/TFMessage"
CLOCK_SCHEMA_NAME = "rosgraph_msgs/msg/Clock"
FLOAT64_MULTI_ARRAY_SCHEMA_NAME = "std_msgs/msg/Float64MultiArray"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"

_DEPENDENCY_SEPARATOR = "=" * 80

_JOINT_STATE_MSG = """\
# This is a message that holds data to describe the state of a set of torque controlled joints.
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#  * the velocity of the joint (rad/s or m/s) and
#  * the effort that is applied in the joint (Nm or N).
#
# Each joint is uniquely identified by its name
# The header specifies the time at which the joint states were recorded. All the joint states
# in one message have to be recorded at the same time.
#
# This message consists of a multiple arrays, one for each part of the joint state.
# The goal is to make each of the fields optional. When e.g. your joints have no
# effort associated with them, you can leave the effort array empty.
#
# All arrays in this message should have the same size, or be empty.
# This is the only way to uniquely associate the joint name with the correct
# states.

std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
"""

_HEADER_MSG = """\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
"""

_TIME_MSG = """\
# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component.
# e.g.
# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}
# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}
uint32 nanosec
"""

_STRING_MSG = """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

string data
"""

_TF_MESSAGE_MSG = """\
geometry_msgs/TransformStamped[] transforms
"""

_TRANSFORM_STAMPED_MSG = """\
# This expresses a transform from coordinate frame header.frame_id
# to the coordinate frame child_frame_id at the time of header.stamp
#
# This message is mostly used by the
# <a href="https://docs.ros.org/en/rolling/p/tf2/">tf2</a> package.
# See its documentation for more information.
#
# The child_frame_id is necessary in addition to the frame_id
# in the Header to communicate the full reference for the transform
# in a self contained message.

# The frame id in the header is used as the reference frame of this transform.
std_msgs/Header header

# The frame id of the child frame to which this transform points.
string child_frame_id

# Translation and rotation in 3-dimensions of child_frame_id from header.frame_id.
Transform transform
"""

_TRANSFORM_MSG = """\
# This represents the transform between two coordinate frames in free space.

Vector3 translation
Quaternion rotation
"""

_VECTOR3_MSG = """\
# This represents a vector in free space.

# This is semantically different than a point.
# A vector is always anchored at the origin.
# When a transform is applied to a vector, only the rotational component is applied.

float64 x
float64 y
float64 z
"""

_QUATERNION_MSG = """\
# This represents an orientation in free space in quaternion form.

float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""


_DEPRECATED_EXAMPLE = """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.
"""

_FLOAT64_MULTI_ARRAY_MSG = _DEPRECATED_EXAMPLE + """\

# Please look at the MultiArrayLayout message definition for
# documentation on all multiarrays.

MultiArrayLayout  layout        # specification of data layout
float64[]         data          # array of data
"""

_MULTI_ARRAY_LAYOUT_MSG = _DEPRECATED_EXAMPLE + """\

# The multiarray declares a generic multi-dimensional array of a
# particular data type.  Dimensions are ordered from outer most
# to inner most.
#
# Accessors should ALWAYS be written in terms of dimension stride
# and specified outer-most dimension first.
#
# multiarray(i,j,k) = data[data_offset + dim_stride[1]*i + dim_stride[2]*j + k]
#
# A standard, 3-channel 640x480 image with interleaved color channels
# would be specified as:
#
# dim[0].label  = "height"
# dim[0].size   = 480
# dim[0].stride = 3*640*480 = 921600  (note dim[0] stride is just size of image)
# dim[1].label  = "width"
# dim[1].size   = 640
# dim[1].stride = 3*640 = 1920
# dim[2].label  = "channel"
# dim[2].size   = 3
# dim[2].stride = 3
#
# multiarray(i,j,k) refers to the ith row, jth column, and kth channel.

MultiArrayDimension[] dim # Array of dimension properties
uint32 data_offset        # padding bytes at front of data
"""

_MULTI_ARRAY_DIMENSION_MSG = _DEPRECATED_EXAMPLE + """\

string label   # label of given dimension
uint32 size    # size of given dimension (in type units)
uint32 stride  # stride of given dimension
"""


_CLOCK_MSG = """\
# This message communicates the current time.
#
# For more information, see https://design.ros2.org/articles/clock_and_time.html.
builtin_interfaces/Time clock
"""


def _concatenate_msgdefs(root_text: str, dependencies: Sequence[tuple[str, str]]) -> str:
    """Join a root .msg text and its (``pkg/Type``, .msg text) dependencies as ``ros2msg``."""
    parts = [root_text]
    for type_name, text in dependencies:
        parts.append(f"{_DEPENDENCY_SEPARATOR}\nMSG: {type_name}\n{text}")
    return "".join(parts)


JOINT_STATE_SCHEMA: str = _concatenate_msgdefs(
    _JOINT_STATE_MSG,
    [("std_msgs/Header", _HEADER_MSG), ("builtin_interfaces/Time", _TIME_MSG)],
)
"""``ros2msg`` text of ``sensor_msgs/msg/JointState`` with its dependencies."""

CLOCK_SCHEMA: str = _concatenate_msgdefs(_CLOCK_MSG, [("builtin_interfaces/Time", _TIME_MSG)])
"""``ros2msg`` text of ``rosgraph_msgs/msg/Clock`` with its dependency."""

FLOAT64_MULTI_ARRAY_SCHEMA: str = _concatenate_msgdefs(
    _FLOAT64_MULTI_ARRAY_MSG,
    [("std_msgs/MultiArrayLayout", _MULTI_ARRAY_LAYOUT_MSG),
     ("std_msgs/MultiArrayDimension", _MULTI_ARRAY_DIMENSION_MSG)],
)
"""``ros2msg`` text of ``std_msgs/msg/Float64MultiArray`` with its dependencies."""

STRING_SCHEMA: str = _STRING_MSG
"""``ros2msg`` text of ``std_msgs/msg/String`` (no dependencies)."""

TF_MESSAGE_SCHEMA: str = _concatenate_msgdefs(
    _TF_MESSAGE_MSG,
    [
        ("geometry_msgs/TransformStamped", _TRANSFORM_STAMPED_MSG),
        ("std_msgs/Header", _HEADER_MSG),
        ("builtin_interfaces/Time", _TIME_MSG),
        ("geometry_msgs/Transform", _TRANSFORM_MSG),
        ("geometry_msgs/Vector3", _VECTOR3_MSG),
        ("geometry_msgs/Quaternion", _QUATERNION_MSG),
    ],
)
"""``ros2msg`` text of ``tf2_msgs/msg/TFMessage`` with its dependencies."""

_ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
"""CDR encapsulation header: kind CDR_LE (0x0001, big endian) and options 0."""

_ENCAPSULATION_BYTES = len(_ENCAPSULATION_CDR_LE)
_NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_UINT32_MAX = 2**32 - 1


class _TemplateBuilder:
    """Writes one little-endian CDR message and records where the per-row values go.

    Offsets returned are in bytes from the start of the message, encapsulation header
    included; alignment is computed from the start of the payload, as CDR requires.
    """

    def __init__(self) -> None:
        self._data = bytearray(_ENCAPSULATION_CDR_LE)

    def _align(self, size_bytes: int) -> None:
        payload_offset = len(self._data) - _ENCAPSULATION_BYTES
        self._data += bytes(-payload_offset % size_bytes)

    def uint32(self, value: int) -> None:
        if not 0 <= value <= _UINT32_MAX:
            raise FdoPinError("CDR uint32", f"{value} does not fit in 32 unsigned bits")
        self._align(4)
        self._data += struct.pack("<I", value)

    def string(self, value: str, source: str) -> None:
        if "\0" in value:
            raise FdoPinError(source, f"{value!r} contains a NUL character")
        encoded = value.encode("utf-8")
        self.uint32(len(encoded) + 1)
        self._data += encoded + b"\0"

    def reserve(self, size_bytes: int, alignment_bytes: int) -> int:
        """Leave ``size_bytes`` zero bytes at the given alignment; return their offset."""
        self._align(alignment_bytes)
        offset = len(self._data)
        self._data += bytes(size_bytes)
        return offset

    def float64_sequence(self, count: int) -> int:
        """Write a float64 sequence of ``count`` zeros; return the offset of its first value."""
        self.uint32(count)
        if count == 0:  # no elements -> no padding to 8 after the length
            return len(self._data)
        return self.reserve(8 * count, 8)

    def template(self) -> npt.NDArray[np.uint8]:
        return np.frombuffer(bytes(self._data), dtype=np.uint8)


@dataclass(frozen=True)
class _JointStateLayout:
    """Byte template of one JointState message and the offsets of its variable slots."""

    template: npt.NDArray[np.uint8]
    stamp_offset: int
    position_offset: int
    velocity_offset: int
    effort_offset: int


@functools.lru_cache(maxsize=64)  # one layout per topic of a run, reused for every batch
def _joint_state_layout(
    names: tuple[str, ...], frame_id: str, has_velocity: bool, has_effort: bool
) -> _JointStateLayout:
    joint_count = len(names)
    builder = _TemplateBuilder()
    stamp_offset = builder.reserve(8, 4)  # int32 sec, uint32 nanosec
    builder.string(frame_id, "frame_id")
    builder.uint32(joint_count)
    for name in names:
        builder.string(name, "joint name")
    position_offset = builder.float64_sequence(joint_count)
    velocity_offset = builder.float64_sequence(joint_count if has_velocity else 0)
    effort_offset = builder.float64_sequence(joint_count if has_effort else 0)
    return _JointStateLayout(
        builder.template(), stamp_offset, position_offset, velocity_offset, effort_offset
    )


def _put_float64(
    messages: npt.NDArray[np.uint8], offset: int, values: npt.ArrayLike, source: str, column_count: int
) -> None:
    """Write ``values`` (N, column_count) as little-endian float64 into bytes ``offset ..`` of each of
    the N rows of ``messages``."""
    array = np.asarray(values)
    row_count = messages.shape[0]
    if array.shape != (row_count, column_count):
        raise FdoPinError(
            source, f"shape {array.shape} is not ({row_count}, {column_count}) (steps, columns)"
        )
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise FdoPinError(source, f"dtype {array.dtype} is not a real number type")
    messages[:, offset : offset + 8 * column_count].view("<f8")[...] = array


def time_bytes(stamps_ns: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Return (N, 8) bytes of builtin_interfaces/Time (int32 sec, uint32 nanosec) per stamp.

    ``stamps_ns`` are integer nanoseconds; negative stamps floor, so nanosec stays in
    [0, 1e9) as ROS 2 requires (-1.7 s -> sec -2, nanosec 3e8). Every encoder below takes
    these bytes in place of its stamps (one conversion for all the topics of a batch).
    """
    stamps = np.asarray(stamps_ns)
    if stamps.ndim == 2 and stamps.dtype == np.uint8 and stamps.shape[1] == 8:  # converted already
        return stamps
    if stamps.ndim != 1:
        raise FdoPinError("stamps_ns", f"shape {stamps.shape} is not (N,)")
    if stamps.size and not np.issubdtype(stamps.dtype, np.integer):
        raise FdoPinError("stamps_ns", f"dtype {stamps.dtype} is not an integer type (ns)")
    sec, nanosec = np.divmod(stamps.astype(np.int64), _NS_PER_S)
    if sec.size and (sec.min() < _INT32_MIN or sec.max() > _INT32_MAX):
        raise FdoPinError("stamps_ns", "seconds do not fit builtin_interfaces/Time int32 sec")
    time_fields = np.empty((stamps.size, 2), dtype="<u4")
    time_fields[:, 0] = sec.astype("<i4").view("<u4")
    time_fields[:, 1] = nanosec
    return time_fields.view(np.uint8).reshape(stamps.size, 8)


def _message_rows(out: npt.NDArray[np.uint8] | None, count: int, template: npt.NDArray[np.uint8]
                  ) -> npt.NDArray[np.uint8]:
    """``count`` rows of ``template`` to fill, or ``out``: an (N, message_length) array whose rows hold
    this layout's template already (a previous call's rows, kept), where only the variable slots
    are written."""
    if out is None:
        messages = np.empty((count, template.size), dtype=np.uint8)
        messages[:] = template
        return messages
    if out.shape != (count, template.size):
        raise FdoPinError("out", f"shape {out.shape} is not ({count}, {template.size}) (steps, message length)")
    return out


def _split_rows(messages: npt.NDArray[np.uint8]) -> list[bytes]:
    """Return each row of an (N, message_length) byte array as one ``bytes`` object."""
    # A void ("V") view keeps trailing NUL bytes; an "S" view would strip them.
    rows = np.ascontiguousarray(messages).view(f"V{messages.shape[1]}").reshape(-1)
    return rows.tolist()


def joint_state_rows(
    stamps_ns: npt.ArrayLike,
    names: Sequence[str],
    position: npt.ArrayLike,
    velocity: npt.ArrayLike | None,
    effort: npt.ArrayLike | None,
    frame_id: str = "",
    out: npt.NDArray[np.uint8] | None = None,
) -> npt.NDArray[np.uint8]:
    """Encode one ``sensor_msgs/msg/JointState`` CDR_LE message per row, as row k of one
    ``(N, message_length)`` byte array (every message of a layout has the same length).

    :param stamps_ns: (N,) integer header stamps, ns (a run log's: its log times), or their
        :func:`time_bytes`.
    :param names: the n joint names, in column order.
    :param position: (N, n) joint positions, rad or m.
    :param velocity: (N, n) joint velocities, rad/s or m/s; ``None`` -> empty array.
    :param effort: (N, n) joint efforts, N m or N; ``None`` -> empty array.
    :param frame_id: ``header.frame_id`` of every message.
    :param out: rows to write into, holding this layout's messages already (see :func:`_message_rows`).
    :return: (N, message_length) uint8, each row a message with the 4-byte encapsulation header,
        ready for MCAP (schema :data:`JOINT_STATE_SCHEMA`, message encoding ``cdr``).
    """
    names = tuple(names)
    stamp_bytes = time_bytes(stamps_ns)
    step_count, joint_count = stamp_bytes.shape[0], len(names)
    layout = _joint_state_layout(names, frame_id, velocity is not None, effort is not None)

    messages = _message_rows(out, step_count, layout.template)
    messages[:, layout.stamp_offset : layout.stamp_offset + 8] = stamp_bytes
    slots = [("position", position, layout.position_offset)]
    if velocity is not None:
        slots.append(("velocity", velocity, layout.velocity_offset))
    if effort is not None:
        slots.append(("effort", effort, layout.effort_offset))
    for source, values, offset in slots:
        _put_float64(messages, offset, values, source, joint_count)
    return messages


def encode_joint_states(
    stamps_ns: npt.ArrayLike,
    names: Sequence[str],
    position: npt.ArrayLike,
    velocity: npt.ArrayLike | None,
    effort: npt.ArrayLike | None,
    frame_id: str = "",
) -> list[bytes]:
    """The messages of :func:`joint_state_rows`, one ``bytes`` each."""
    return _split_rows(joint_state_rows(stamps_ns, names, position, velocity, effort, frame_id))


@functools.lru_cache(maxsize=64)  # one template per topic of a run, reused for every batch
def _float64_array_layout(label: str, count: int) -> tuple[npt.NDArray[np.uint8], int]:
    builder = _TemplateBuilder()
    builder.uint32(1)  # layout.dim: one dimension
    builder.string(label, "dimension label")
    builder.uint32(count)  # size
    builder.uint32(count)  # stride
    builder.uint32(0)  # data_offset
    data_offset = builder.float64_sequence(count)
    return builder.template(), data_offset


def float64_multi_array_rows(label: str, values: npt.ArrayLike, out: npt.NDArray[np.uint8] | None = None
                             ) -> npt.NDArray[np.uint8]:
    """Encode one ``std_msgs/msg/Float64MultiArray`` CDR_LE message per row of ``values``, as row k of
    one ``(N, message_length)`` byte array: one dimension (``layout.dim[0]``: ``label``, size = stride
    = n, ``data_offset`` 0) and ``data`` = row k.

    :param label: ``layout.dim[0].label`` of every message (a run log's: the joint names).
    :param values: (N, n) values, in the unit the topic declares.
    :param out: rows to write into, holding this layout's messages already (see :func:`_message_rows`).
    :return: (N, message_length) uint8, each row a message with the 4-byte encapsulation header,
        ready for MCAP (schema :data:`FLOAT64_MULTI_ARRAY_SCHEMA`, message encoding ``cdr``).
    """
    values = np.asarray(values)
    if values.ndim != 2:
        raise FdoPinError("values", f"shape {values.shape} is not (N, n) (steps, columns)")
    template, data_offset = _float64_array_layout(label, values.shape[1])
    messages = _message_rows(out, values.shape[0], template)
    _put_float64(messages, data_offset, values, "values", values.shape[1])
    return messages


@functools.lru_cache(maxsize=64)  # one layout per robot, reused for every batch
def _tf_message_layout(parents: tuple[str, ...], children: tuple[str, ...]
                       ) -> tuple[npt.NDArray[np.uint8], list[int], list[int]]:
    builder = _TemplateBuilder()
    builder.uint32(len(parents))
    stamp_offsets, pose_offsets = [], []
    for parent, child in zip(parents, children):
        stamp_offsets.append(builder.reserve(8, 4))  # header.stamp: int32 sec, uint32 nanosec
        builder.string(parent, "parent frame")
        builder.string(child, "child frame")
        pose_offsets.append(builder.reserve(8 * 7, 8))  # translation x y z, rotation x y z w
    return builder.template(), stamp_offsets, pose_offsets


def tf_message_rows(
    stamps_ns: npt.ArrayLike,
    parents: Sequence[str],
    children: Sequence[str],
    translations: npt.ArrayLike,
    rotations: npt.ArrayLike,
    out: npt.NDArray[np.uint8] | None = None,
) -> npt.NDArray[np.uint8]:
    """Encode one ``tf2_msgs/msg/TFMessage`` CDR_LE message per stamp, m transforms each, as row k
    of one ``(N, message_length)`` byte array.

    Transform j of every message goes from frame ``parents[j]`` (``header.frame_id``) to frame
    ``children[j]`` (``child_frame_id``) and is stamped with the message's stamp.

    :param stamps_ns: (N,) integer stamps, ns (a run log's: its log times), or their :func:`time_bytes`.
    :param translations: (N, m, 3) translation of the child frame in the parent frame, m.
    :param rotations: (N, m, 4) unit quaternion (x, y, z, w) of the child frame in the parent frame.
    :param out: rows to write into, holding this layout's messages already (see :func:`_message_rows`).
    :return: (N, message_length) uint8, each row a message with the 4-byte encapsulation header,
        ready for MCAP (schema :data:`TF_MESSAGE_SCHEMA`, message encoding ``cdr``).
    """
    parents, children = list(parents), list(children)
    if len(parents) != len(children):
        raise FdoPinError("children", f"{len(children)} child frames for {len(parents)} parent frames")
    stamp_bytes = time_bytes(stamps_ns)
    step_count, transform_count = stamp_bytes.shape[0], len(parents)
    template, stamp_offsets, pose_offsets = _tf_message_layout(tuple(parents), tuple(children))
    translations, rotations = np.asarray(translations), np.asarray(rotations)
    if translations.shape != (step_count, transform_count, 3) or rotations.shape != (step_count, transform_count, 4):
        raise FdoPinError("translations", f"shapes {translations.shape} and {rotations.shape} are not "
                                          f"({step_count}, {transform_count}, 3) and (..., 4)")
    messages = _message_rows(out, step_count, template)
    for j, (stamp_offset, pose_offset) in enumerate(zip(stamp_offsets, pose_offsets)):
        messages[:, stamp_offset : stamp_offset + 8] = stamp_bytes
        _put_float64(messages, pose_offset, translations[:, j], "translations", 3)
        _put_float64(messages, pose_offset + 24, rotations[:, j], "rotations", 4)
    return messages


def encode_tf_messages(
    stamps_ns: npt.ArrayLike,
    parents: Sequence[str],
    children: Sequence[str],
    translations: npt.ArrayLike,
    rotations: npt.ArrayLike,
) -> list[bytes]:
    """The messages of :func:`tf_message_rows`, one ``bytes`` each."""
    return _split_rows(tf_message_rows(stamps_ns, parents, children, translations, rotations))


def clock_rows(stamps_ns: npt.ArrayLike, out: npt.NDArray[np.uint8] | None = None) -> npt.NDArray[np.uint8]:
    """Encode one ``rosgraph_msgs/msg/Clock`` CDR_LE message per stamp (schema :data:`CLOCK_SCHEMA`),
    as row k of one ``(N, 12)`` byte array: the encapsulation header, then ``clock`` (int32 sec,
    uint32 nanosec).

    :param stamps_ns: (N,) integer times, ns since the Unix epoch, or their :func:`time_bytes`.
    :param out: rows to write into, holding these messages already (see :func:`_message_rows`).
    """
    stamp_bytes = time_bytes(stamps_ns)
    template = np.frombuffer(_ENCAPSULATION_CDR_LE + bytes(8), dtype=np.uint8)
    messages = _message_rows(out, stamp_bytes.shape[0], template)
    messages[:, _ENCAPSULATION_BYTES:] = stamp_bytes
    return messages


def encode_clocks(stamps_ns: npt.ArrayLike) -> list[bytes]:
    """The messages of :func:`clock_rows`, one ``bytes`` each."""
    return _split_rows(clock_rows(stamps_ns))


def encode_string(text: str) -> bytes:
    """One ``std_msgs/msg/String`` CDR_LE message holding ``text`` (schema :data:`STRING_SCHEMA`)."""
    builder = _TemplateBuilder()
    builder.string(text, "string data")
    return builder.template().tobytes()
