"""The bulk CDR encoders produce mcap-ros2-support's bytes and decode back through MCAP."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from fdo_pin.errors import FdoPinError
from fdo_pin.runlog.cdr import (
    FLOAT64_MULTI_ARRAY_SCHEMA,
    FLOAT64_MULTI_ARRAY_SCHEMA_NAME,
    JOINT_STATE_SCHEMA,
    JOINT_STATE_SCHEMA_NAME,
    STRING_SCHEMA,
    STRING_SCHEMA_NAME,
    TF_MESSAGE_SCHEMA,
    TF_MESSAGE_SCHEMA_NAME,
    clock_rows,
    encode_clocks,
    encode_joint_states,
    encode_string,
    encode_tf_messages,
    float64_multi_array_rows,
    joint_state_rows,
    tf_message_rows,
    time_bytes,
)
from fdo_pin.runlog.cdr_decode import decode_float64_arrays

NS_PER_S = 1_000_000_000
SEPARATOR = "=" * 80

# Stamps in ns: zero, sub-second, nonzero sec + nanosec, 1 kHz steps, negative
# (sec floors to -2 with nanosec 3e8) and the largest int32 second.
STAMPS_NS = np.array(
    [
        0,
        1,
        999_999_999,
        1_000_000_000,
        12 * NS_PER_S + 345_678_901,
        10 * NS_PER_S - 1_000_000,
        -1_700_000_000,
        (2**31 - 1) * NS_PER_S + 999_999_999,
    ],
    dtype=np.int64,
)

SPECIAL_VALUES = np.array(
    [np.nan, np.inf, -np.inf, -0.0, 0.0, -1.5, 5e-324, -1.7976931348623157e308, np.pi]
)


def reference_encoder(schema_name: str, schema_text: str) -> Any:
    """mcap-ros2-support's own encoder, as ``mcap_ros2.writer.Writer`` builds it."""
    return serialize_dynamic(schema_name, schema_text)[schema_name]


def ros_time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // NS_PER_S, "nanosec": stamp_ns % NS_PER_S}


def joint_values(step_count: int, joint_count: int, seed: int) -> np.ndarray:
    """(step_count, joint_count) floats mixing random, negative and special values."""
    values = np.random.default_rng(seed).normal(scale=10.0, size=(step_count, joint_count))
    flat = values.reshape(-1)
    flat[: min(flat.size, SPECIAL_VALUES.size)] = SPECIAL_VALUES[: flat.size]
    return values


def joint_names(joint_count: int, first_length: int) -> list[str]:
    """Names whose byte lengths start at ``first_length`` and then cycle through 1..9."""
    return ["q" * ((first_length - 1 + index) % 9 + 1) for index in range(joint_count)]


def as_bits(values: Any) -> np.ndarray:
    """float64 bit patterns, so NaN, -0.0 and inf compare exactly."""
    return np.asarray(values, dtype=np.float64).view(np.uint64)


def reference_joint_states(
    stamps_ns: np.ndarray,
    names: Sequence[str],
    position: np.ndarray,
    velocity: np.ndarray | None,
    effort: np.ndarray | None,
    frame_id: str,
) -> list[bytes]:
    encode = reference_encoder(JOINT_STATE_SCHEMA_NAME, JOINT_STATE_SCHEMA)
    return [
        encode(
            {
                "header": {"stamp": ros_time(int(stamps_ns[row])), "frame_id": frame_id},
                "name": list(names),
                "position": position[row].tolist(),
                "velocity": [] if velocity is None else velocity[row].tolist(),
                "effort": [] if effort is None else effort[row].tolist(),
            }
        )
        for row in range(len(stamps_ns))
    ]


def test_schemas_have_ros2msg_dependency_blocks_that_mcap_ros2_parses() -> None:
    for schema_name, schema, dependencies in [
        (
            JOINT_STATE_SCHEMA_NAME,
            JOINT_STATE_SCHEMA,
            ["std_msgs/Header", "builtin_interfaces/Time"],
        ),
        (
            TF_MESSAGE_SCHEMA_NAME,
            TF_MESSAGE_SCHEMA,
            ["geometry_msgs/TransformStamped", "std_msgs/Header", "builtin_interfaces/Time",
             "geometry_msgs/Transform", "geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
        ),
        (STRING_SCHEMA_NAME, STRING_SCHEMA, []),
    ]:
        assert not schema.startswith(SEPARATOR)  # root definition comes first, undelimited
        for dependency in dependencies:
            assert f"\n{SEPARATOR}\nMSG: {dependency}\n" in schema
        encoders = serialize_dynamic(schema_name, schema)
        assert {schema_name, *dependencies} <= set(encoders)
    assert "\nint32 sec\n" in JOINT_STATE_SCHEMA  # ROS 2 Time: signed seconds


def test_joint_state_layout_matches_hand_written_cdr() -> None:
    """Independent of mcap-ros2-support: one joint "a", stamp 2 s + 3 ns, frame "w"."""
    (message,) = encode_joint_states(
        np.array([2 * NS_PER_S + 3]), ["a"], np.array([[1.5]]), np.array([[-2.0]]), None, "w"
    )
    expected = (
        b"\x00\x01\x00\x00"  # encapsulation: CDR_LE, options 0
        + struct.pack("<iI", 2, 3)  # payload 0: header.stamp
        + struct.pack("<I", 2) + b"w\x00" + b"\x00\x00"  # payload 8: frame_id, pad to 4
        + struct.pack("<I", 1)  # payload 16: name count
        + struct.pack("<I", 2) + b"a\x00" + b"\x00\x00"  # payload 20: "a", pad to 4
        + struct.pack("<I", 1)  # payload 28: position count
        + struct.pack("<d", 1.5)  # payload 32: already 8-aligned, no padding
        + struct.pack("<I", 1) + b"\x00" * 4  # payload 40: velocity count, pad to 48
        + struct.pack("<d", -2.0)  # payload 48: velocity
        + struct.pack("<I", 0)  # payload 56: empty effort, length only, no padding
    )
    assert message == expected


@pytest.mark.parametrize("joint_count", [1, 2, 7])
@pytest.mark.parametrize("first_name_length", range(1, 10))
@pytest.mark.parametrize(
    "with_velocity, with_effort",
    [(True, True), (False, False), (True, False), (False, True)],
    ids=["pve", "p", "pv", "pe"],
)
def test_joint_states_equal_mcap_ros2_bytes(
    joint_count: int, first_name_length: int, with_velocity: bool, with_effort: bool
) -> None:
    step_count = STAMPS_NS.size
    names = joint_names(joint_count, first_name_length)
    position = joint_values(step_count, joint_count, seed=1)
    velocity = -joint_values(step_count, joint_count, seed=2) if with_velocity else None
    effort = joint_values(step_count, joint_count, seed=3)[::-1] if with_effort else None

    ours = encode_joint_states(STAMPS_NS, names, position, velocity, effort)

    assert ours == reference_joint_states(STAMPS_NS, names, position, velocity, effort, "")


@pytest.mark.parametrize(
    "frame_id", ["", "w", "ab", "abc", "base", "world", "base_lnk", "é", "基座"]
)
def test_joint_states_equal_mcap_ros2_bytes_for_frame_ids(frame_id: str) -> None:
    names = ["shoulder_pan", "é", "x"]  # a 2-byte UTF-8 name shifts alignment by bytes
    position = joint_values(STAMPS_NS.size, 3, seed=4)
    velocity = joint_values(STAMPS_NS.size, 3, seed=5)

    ours = encode_joint_states(STAMPS_NS, names, position, velocity, None, frame_id)

    assert ours == reference_joint_states(STAMPS_NS, names, position, velocity, None, frame_id)


def test_joint_states_accept_non_native_layouts_and_one_row() -> None:
    """Big-endian, Fortran-ordered and integer inputs encode as their float64 values."""
    position = np.asfortranarray(joint_values(4, 3, seed=6)).astype(">f8")
    effort = np.arange(12, dtype=np.int32).reshape(4, 3)
    names = ["a", "bb", "ccc"]

    ours = encode_joint_states(STAMPS_NS[:4], names, position, None, effort)
    single = encode_joint_states(STAMPS_NS[2:3], names, position[2:3], None, effort[2:3])

    expected = reference_joint_states(
        STAMPS_NS[:4], names, position.astype(np.float64), None, effort.astype(np.float64), ""
    )
    assert ours == expected
    assert single == [expected[2]]


def reference_tf_messages(stamps_ns: np.ndarray, frames: Sequence[tuple[str, str]], poses: np.ndarray) -> list[bytes]:
    encode = reference_encoder(TF_MESSAGE_SCHEMA_NAME, TF_MESSAGE_SCHEMA)
    return [
        encode({"transforms": [
            {"header": {"stamp": ros_time(int(stamp)), "frame_id": parent}, "child_frame_id": child,
             "transform": {"translation": dict(zip("xyz", pose[:3].tolist())),
                           "rotation": dict(zip("xyzw", pose[3:].tolist()))}}
            for (parent, child), pose in zip(frames, row)]})
        for stamp, row in zip(stamps_ns, poses)
    ]


@pytest.mark.parametrize("transform_count", [0, 1, 2, 7])
@pytest.mark.parametrize("name_length", [1, 2, 3, 4, 5])
def test_tf_messages_equal_mcap_ros2_bytes(transform_count: int, name_length: int) -> None:
    """Frame name lengths decide the padding before each 8-aligned pose."""
    frames = [("p" * name_length + str(j), "child_" + "c" * j) for j in range(transform_count)]
    poses = joint_values(STAMPS_NS.size, 7 * transform_count, seed=13).reshape(STAMPS_NS.size, transform_count, 7)
    ours = encode_tf_messages(STAMPS_NS, [p for p, _ in frames], [c for _, c in frames], poses[..., :3], poses[..., 3:])
    expected = reference_tf_messages(STAMPS_NS, frames, poses)
    assert ours == expected


@pytest.mark.parametrize("text", ["", "a", "<robot name='é'/>", "x" * 1001])
def test_string_equals_mcap_ros2_bytes(text: str) -> None:
    assert encode_string(text) == reference_encoder(STRING_SCHEMA_NAME, STRING_SCHEMA)({"data": text})


@pytest.mark.parametrize(
    "parents, children, translations, rotations",
    [(["a"], [], np.zeros((1, 1, 3)), np.zeros((1, 1, 4))),
     (["a"], ["b"], np.zeros((1, 1, 4)), np.zeros((1, 1, 4))),
     (["a"], ["b"], np.zeros((2, 1, 3)), np.zeros((2, 1, 4))),
     (["a\0"], ["b"], np.zeros((1, 1, 3)), np.zeros((1, 1, 4)))],
)
def test_tf_messages_refuse_bad_input(parents, children, translations, rotations) -> None:
    with pytest.raises(FdoPinError):
        encode_tf_messages(np.zeros(1, dtype=np.int64), parents, children, translations, rotations)


def write_mcap(
    path: Path,
    channels: Sequence[tuple[str, str, str, Sequence[bytes]]],
    stamps_ns: np.ndarray,
) -> None:
    """Write (topic, schema name, schema text, messages) channels with plain ``mcap``."""
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2", library="fdo-pin test")
        for topic, schema_name, schema_text, messages in channels:
            schema_id = writer.register_schema(schema_name, "ros2msg", schema_text.encode())
            channel_id = writer.register_channel(topic, "cdr", schema_id)
            for sequence, (stamp_ns, data) in enumerate(zip(stamps_ns, messages)):
                writer.add_message(channel_id, int(stamp_ns), data, int(stamp_ns), sequence)
        writer.finish()


def test_mcap_file_decodes_back_to_the_same_numbers(tmp_path: Path) -> None:
    stamps_ns = np.sort(np.abs(STAMPS_NS))  # MCAP log times are unsigned
    step_count, names = stamps_ns.size, ["shoulder", "elbow", "wrist_1", "é"]
    position = joint_values(step_count, 4, seed=9)
    velocity = joint_values(step_count, 4, seed=10)
    effort = joint_values(step_count, 4, seed=11)
    poses = joint_values(step_count, 14, seed=12).reshape(step_count, 2, 7)
    path = tmp_path / "run.mcap"
    joint_state_messages = encode_joint_states(
        stamps_ns, names, position, velocity, effort, "base_link"
    )
    tf_messages = encode_tf_messages(stamps_ns, ["world", "shoulder"], ["shoulder", "elbow"],
                                     poses[..., :3], poses[..., 3:])
    write_mcap(
        path,
        [
            ("/joint_states", JOINT_STATE_SCHEMA_NAME, JOINT_STATE_SCHEMA, joint_state_messages),
            ("/tf", TF_MESSAGE_SCHEMA_NAME, TF_MESSAGE_SCHEMA, tf_messages),
        ],
        stamps_ns,
    )

    decoded: dict[str, list[Any]] = {"/joint_states": [], "/tf": []}
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages(log_time_order=False):
            decoded[channel.topic].append(message)

    joint_states = decoded["/joint_states"]
    assert len(joint_states) == step_count
    for row, message in enumerate(joint_states):
        stamp = message.header.stamp
        assert stamp.sec * NS_PER_S + stamp.nanosec == stamps_ns[row]
        assert 0 <= stamp.nanosec < NS_PER_S
        assert message.header.frame_id == "base_link"
        assert message.name == names
        np.testing.assert_array_equal(as_bits(message.position), as_bits(position[row]))
        np.testing.assert_array_equal(as_bits(message.velocity), as_bits(velocity[row]))
        np.testing.assert_array_equal(as_bits(message.effort), as_bits(effort[row]))

    transforms = decoded["/tf"]
    assert len(transforms) == step_count
    for row, message in enumerate(transforms):
        assert [(t.header.frame_id, t.child_frame_id) for t in message.transforms] == [("world", "shoulder"),
                                                                                     ("shoulder", "elbow")]
        for transform, pose in zip(message.transforms, poses[row]):
            stamp = transform.header.stamp
            assert stamp.sec * NS_PER_S + stamp.nanosec == stamps_ns[row]
            t, r = transform.transform.translation, transform.transform.rotation
            np.testing.assert_array_equal(as_bits([t.x, t.y, t.z, r.x, r.y, r.z, r.w]), as_bits(pose))


def test_negative_stamp_decodes_to_floored_seconds() -> None:
    """-1.7 s is {sec: -2, nanosec: 3e8}; needs the schema's own int32 ``sec``."""
    schema = Schema(
        id=1, name=JOINT_STATE_SCHEMA_NAME, encoding="ros2msg", data=JOINT_STATE_SCHEMA.encode()
    )
    decode = DecoderFactory().decoder_for("cdr", schema)
    assert decode is not None
    (message,) = encode_joint_states(
        np.array([-1_700_000_000]), ["a"], np.zeros((1, 1)), None, None
    )

    stamp = decode(message).header.stamp

    assert (stamp.sec, stamp.nanosec) == (-2, 300_000_000)


@pytest.mark.parametrize(
    "arguments, source",
    [
        ({"names": ["a", "b"]}, "position"),  # 2 names, 1 position column
        ({"velocity": np.zeros((3, 2))}, "velocity"),
        ({"effort": np.zeros((2, 1))}, "effort"),
        ({"stamps_ns": np.array([0.0, 1.0, 2.0])}, "stamps_ns"),  # float ns refused
        ({"stamps_ns": np.array([0, 1, 2**31 * NS_PER_S])}, "stamps_ns"),  # int32 sec overflow
        ({"names": ["a\0"]}, "joint name"),
        ({"frame_id": "w\0"}, "frame_id"),
        ({"position": np.array([["x"], ["y"], ["z"]])}, "position"),
    ],
)
def test_joint_states_refuse_bad_input(arguments: dict[str, Any], source: str) -> None:
    call: dict[str, Any] = {
        "stamps_ns": np.array([0, 1, 2]),
        "names": ["a"],
        "position": np.zeros((3, 1)),
        "velocity": None,
        "effort": None,
    }
    call.update(arguments)

    with pytest.raises(FdoPinError) as error:
        encode_joint_states(**call)

    assert error.value.source == source


@pytest.mark.parametrize(("joint_count", "label"), [(1, "j"), (2, "shoulder,elbow"), (7, "a,bb,ccc,dddd,e,ff,ggg"),
                                                   (3, ""), (0, "none")])
def test_float64_multi_array_is_mcap_ros2s_bytes_and_decodes_back(joint_count, label):
    values = joint_values(5, joint_count, seed=joint_count)
    ours = float64_multi_array_rows(label, values)
    encode = reference_encoder(FLOAT64_MULTI_ARRAY_SCHEMA_NAME, FLOAT64_MULTI_ARRAY_SCHEMA)
    for row in range(values.shape[0]):
        layout = {"dim": [{"label": label, "size": joint_count, "stride": joint_count}], "data_offset": 0}
        assert ours[row].tobytes() == encode({"layout": layout, "data": values[row].tolist()})
    decoded = decode_float64_arrays([row.tobytes() for row in ours], "topic")
    assert decoded.label == label and np.array_equal(as_bits(decoded.values), as_bits(values))


def test_float64_arrays_of_another_layout_are_refused_naming_the_topic():
    encode = reference_encoder(FLOAT64_MULTI_ARRAY_SCHEMA_NAME, FLOAT64_MULTI_ARRAY_SCHEMA)
    two_dims = encode({"layout": {"dim": [{"label": "a", "size": 1, "stride": 2}, {"label": "b", "size": 2, "stride": 2}],
                                  "data_offset": 0}, "data": [1.0, 2.0]})
    with pytest.raises(FdoPinError, match="^/fdo_pin/x/e: message is not a one-dimensional Float64MultiArray"):
        decode_float64_arrays([two_dims], "/fdo_pin/x/e")
    offset = encode({"layout": {"dim": [{"label": "a", "size": 2, "stride": 2}], "data_offset": 1}, "data": [1.0, 2.0]})
    with pytest.raises(FdoPinError, match="data_offset 1"):
        decode_float64_arrays([offset], "/fdo_pin/x/e")
    rows = float64_multi_array_rows("a,b", np.zeros((2, 2)))
    relabelled = float64_multi_array_rows("a,c", np.zeros((1, 2)))
    with pytest.raises(FdoPinError, match="names or labels change"):
        decode_float64_arrays([rows[0].tobytes(), relabelled[0].tobytes()], "/fdo_pin/x/e")


def test_rows_written_into_kept_rows_equal_fresh_ones() -> None:
    """``out`` rows that hold another batch's messages (what the MCAP writer keeps between batches) and
    stamps given as ``time_bytes`` end up the very bytes of a fresh encoding; a wrong shape is refused."""
    rng = np.random.default_rng(3)
    names, parents, children = ["a", "joint_b"], ["base", "l1"], ["l1", "l2"]
    first, second = STAMPS_NS[:4], STAMPS_NS[4:]

    def encoders(stamps, values, out):
        return [
            clock_rows(stamps, out=out[0]),
            joint_state_rows(stamps, names, values, values + 1, None, out=out[1]),
            float64_multi_array_rows("a,joint_b", values, out=out[2]),
            tf_message_rows(stamps, parents, children, np.stack([values] * 3, -1)[:, :, :3] * 2,
                            np.stack([values] * 4, -1), out=out[3]),
        ]

    kept = encoders(first, rng.normal(size=(4, 2)), [None] * 4)
    values = rng.normal(size=(4, 2))
    fresh = encoders(second, values, [None] * 4)
    reused = encoders(time_bytes(second), values, kept)
    for ours, expected, rows in zip(reused, fresh, kept):
        assert ours is rows and ours.tobytes() == expected.tobytes()
    assert fresh[0][1].tobytes() == encode_clocks(second[1:2])[0]
    with pytest.raises(FdoPinError, match="out"):
        float64_multi_array_rows("a,joint_b", values[:3], out=kept[2])
