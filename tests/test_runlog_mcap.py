"""The MCAP record: log folder and file names, the file's content, ROS 2 and rerun compatibility, endings."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rerun.chunk import RrdReader

from fdo_pin import __version__
from fdo_pin.errors import FdoPinError
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.runlog import log_files, open_run_log
from fdo_pin.runlog.batching import BATCH_SPAN_S
from fdo_pin.runlog.reader import read_run_log
from fdo_pin.runlog.schema import sha256_hex, signal_topics
from fdo_pin.runlog.tf_tree import TfTree
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.simulate import choose_plant

CONTROLLER = "fdo-ntsmc"


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper_2dof")


@pytest.fixture(scope="module")
def scenario(robot):
    return dataclasses.replace(make_scenario(robot, "paper"), duration=2.0)


@pytest.fixture(scope="module")
def logged(robot, scenario, tmp_path_factory):
    """A 2 s paper-arm run logged to MCAP + rrd: (outcome, RunLog), with the wall clock (UTC ns)
    read just before and just after the run as ``log.clock_window``."""
    with open_run_log(tmp_path_factory.mktemp("logs"), robot.name, CONTROLLER) as log:
        before = time.time_ns()
        outcome = run(robot, CONTROLLER, scenario, sinks=log.sinks)
        log.clock_window = (before, time.time_ns())
    return outcome, log


def start_time_ns(path: Path) -> int:
    with open(path, "rb") as stream:
        record = {r.name: r.metadata for r in make_reader(stream).iter_metadata()}["fdo_pin.run"]
    return json.loads(record["start_time_ns"])


def decoded(path: Path) -> dict[str, list]:
    """topic -> [(log_time, publish_time, sequence, ROS message)] decoded by mcap-ros2-support."""
    messages: dict[str, list] = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros in reader.iter_decoded_messages():
            row = (message.log_time, message.publish_time, message.sequence, ros)
            messages.setdefault(channel.topic, []).append(row)
    return messages


def test_file_names_are_utc_time_robot_controller(logged):
    _, log = logged
    assert log.mcap_path.suffix == ".mcap" and log.rrd_path == log.mcap_path.with_suffix(".rrd")
    stamp = log.mcap_path.stem.split("_", 1)[0]
    datetime.strptime(stamp, "%Y%m%dT%H%M%SZ")  # UTC, basic ISO 8601
    assert log.mcap_path.stem == f"{stamp}_paper_2dof_{CONTROLLER}"
    assert log.paths() == {"mcap": str(log.mcap_path), "rrd": str(log.rrd_path)}


def test_ros2_decoder_reads_every_topic_as_logged(logged, robot):
    outcome, log = logged
    signals, t = outcome.record.signals, outcome.record.t
    messages = decoded(log.mcap_path)
    assert sorted(messages) == sorted(["/robot_description", "/tf_static", "/clock", "/tf", "/joint_states", "/reference",
                                       *(f"/fdo_pin/fdo_ntsmc/{name}" for name in (
                                           "desired_acceleration", "tracking_error", "true_disturbance",
                                           "sliding_surface", "disturbance_estimate", "weight_norm",
                                           "torque_command"))])  # the plant's three, fdo-ntsmc's declared signals
    origin = start_time_ns(log.mcap_path)  # the run's start, UTC: no log time in 1970
    assert log.clock_window[0] <= origin <= log.clock_window[1]
    stamps = origin + np.rint(t * 1e9).astype(np.int64)
    joint_states = messages["/joint_states"]
    assert len(joint_states) == len(messages["/clock"]) == t.size
    for topic in ("/robot_description", "/tf_static"):  # latched at the start
        assert messages[topic][0][0] == origin
    for k in (0, 1, 777, t.size - 1):
        log_time, publish_time, sequence, ros = joint_states[k]
        assert log_time == publish_time == stamps[k] == ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec
        clock_time, _, clock_sequence, clock = messages["/clock"][k]
        assert clock_time == stamps[k] == clock.clock.sec * 10**9 + clock.clock.nanosec and clock_sequence == k
        assert sequence == k
        assert list(ros.name) == list(robot.joint_names)
        assert list(ros.position) == signals["q"][k].tolist()
        assert list(ros.velocity) == signals["v"][k].tolist()
        assert list(ros.effort) == signals["tau"][k].tolist()
        reference = messages["/reference"][k][3]
        assert list(reference.position) == signals["q_ref"][k].tolist() and list(reference.effort) == []
        for name, expected in (("tracking_error", signals["q"][k] - signals["q_ref"][k]),
                               ("torque_command", signals["tau_command"][k]),
                               ("disturbance_estimate", signals["omega"][k])):
            time, _, signal_sequence, array = messages[f"/fdo_pin/fdo_ntsmc/{name}"][k]
            assert time == stamps[k] and signal_sequence == k and list(array.data) == expected.tolist()
            [dimension] = array.layout.dim
            assert (dimension.label, dimension.size, dimension.stride) == (",".join(robot.joint_names), robot.dof,
                                                                           robot.dof)
            assert array.layout.data_offset == 0


def test_signal_topics_decode_by_name_in_rosbags_with_their_units(logged, robot):
    """rosbags' AnyReader opens the MCAP as a bag and decodes every signal topic by its type name."""
    from rosbags.highlevel import AnyReader

    outcome, log = logged
    signals = outcome.record.signals
    origin = start_time_ns(log.mcap_path)
    with AnyReader([log.mcap_path]) as reader:
        connections = {c.topic: c for c in reader.connections}
        signal_topics_ = sorted(t for t in connections if t.startswith("/fdo_pin/fdo_ntsmc/"))
        assert {connections[t].msgtype for t in signal_topics_} == {"std_msgs/msg/Float64MultiArray"}
        assert len(signal_topics_) == 7
        error = connections["/fdo_pin/fdo_ntsmc/tracking_error"]
        rows = [(time, reader.deserialize(raw, connection.msgtype)) for connection, time, raw in
                reader.messages(connections=[error])]
        disturbance = [reader.deserialize(raw, connection.msgtype).data for connection, _, raw in
                       reader.messages(connections=[connections["/fdo_pin/fdo_ntsmc/true_disturbance"]])]
    assert [time for time, _ in rows] == (origin + np.rint(outcome.record.t * 1e9).astype(np.int64)).tolist()
    values = np.array([message.data for _, message in rows])
    assert np.array_equal(values, signals["q"] - signals["q_ref"])
    assert np.array_equal(np.array(disturbance), signals["td"])
    assert rows[0][1].layout.dim[0].label == ",".join(robot.joint_names)
    with open(log.mcap_path, "rb") as stream:
        channels = {c.topic: c.metadata for c in make_reader(stream).get_summary().channels.values()}
    assert {key: channels["/fdo_pin/fdo_ntsmc/tracking_error"][key] for key in ("signal", "unit", "label", "joints")} == {
        "signal": "tracking_error", "unit": "rad", "label": "e", "joints": ",".join(robot.joint_names)}
    assert channels["/fdo_pin/fdo_ntsmc/torque_command"]["unit"] == "N·m"


def test_summary_section_chunks_metadata_and_attachments(logged, robot, scenario):
    outcome, log = logged
    with open(log.mcap_path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
        attachments = {record.name: record.data for record in reader.iter_attachments()}
    samples = outcome.record.t.size
    assert summary.statistics.message_count == 11 * samples + 2  # 11 topics per sample, 2 latched
    chunk_samples = round(BATCH_SPAN_S / scenario.dt)
    assert summary.statistics.chunk_count == 1 + math.ceil(samples / chunk_samples)  # first: the latched topics
    assert {index.compression for index in summary.chunk_indexes} == {"zstd"}
    assert max(index.uncompressed_size for index in summary.chunk_indexes) < 2**20
    run_record = {key: json.loads(value) for key, value in metadata["fdo_pin.run"].items()}
    assert run_record["fdo_pin_version"] == __version__
    assert run_record["controller"] == CONTROLLER
    assert run_record["parameters"] == outcome.summary["parameters"]
    assert run_record["scenario_description"] == json.loads(json.dumps(scenario.describe()))
    assert run_record["seed"] == scenario.seed
    assert run_record["plant"] == choose_plant("native")[0]  # run()'s default plant, as simulated
    assert run_record["urdf_sha256"] == sha256_hex(robot.urdf_path.read_bytes())
    assert run_record["edges"] == scenario.edges() and run_record["rms_samples"] == scenario.rms_samples
    assert json.loads(metadata["fdo_pin.status"]["status"]) == "complete"
    assert attachments == {robot.urdf_path.name: robot.urdf_path.read_bytes(),
                           robot.sidecar_path.name: robot.sidecar_path.read_bytes()}


def test_rerun_mcap_convert_gives_scalars_not_blobs(logged, tmp_path):
    outcome, log = logged
    converted = tmp_path / "converted.rrd"
    subprocess.run([sys.executable, "-m", "rerun_cli", "mcap", "convert", str(log.mcap_path), "-o", str(converted)],
                   check=True, capture_output=True)
    chunks = [c for c in RrdReader(converted).stream().to_chunks()
              if c.entity_path == "/joint_states/position" and not c.is_static]
    assert chunks, "no /joint_states/position entity"
    rows = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        assert "Scalars:scalars" in batch.schema.names
        times = batch.column("message_log_time").cast("int64").to_pylist()
        rows += zip(times, batch.column("Scalars:scalars").to_pylist())
    values = np.array([value for _, value in sorted(rows)])
    assert np.array_equal(values, outcome.record.signals["q"])


@pytest.fixture(scope="module")
def ur5_log(tmp_path_factory):
    """A 0.3 s UR5 stress run logged to MCAP only: (robot, outcome, MCAP path)."""
    robot = load_robot("ur5")
    scenario = dataclasses.replace(make_scenario(robot, "stress"), duration=0.3)
    with open_run_log(tmp_path_factory.mktemp("ur5"), robot.name, CONTROLLER, rrd=False) as log:
        outcome = run(robot, CONTROLLER, scenario, sinks=log.sinks)
    return robot, outcome, log.mcap_path


def test_robot_description_and_tf_are_the_robot_for_foxglove(ur5_log):
    robot, outcome, path = ur5_log
    messages = decoded(path)
    with open(path, "rb") as stream:
        channels = {channel.topic: channel.metadata for channel in make_reader(stream).get_summary().channels.values()}
    assert all("offered_qos_profiles" in metadata for metadata in channels.values())  # ROS 2 profile: required
    for topic in ("/robot_description", "/tf_static"):
        [(log_time, _, _, message)] = messages[topic]  # one message at the start, latched the ROS 2 way
        assert log_time == start_time_ns(path) == messages["/joint_states"][0][0]
        assert "  depth: 1\n  reliability: reliable\n  durability: transient_local\n" in channels[topic][
            "offered_qos_profiles"]
    assert "durability: volatile" in channels["/tf"]["offered_qos_profiles"]
    assert messages["/robot_description"][0][3].data == robot.urdf_path.read_text()

    static = messages["/tf_static"][0][3].transforms
    assert {(t.header.frame_id, t.child_frame_id) for t in static} >= {("wrist_3_link", "ee_link")}
    q = outcome.record.signals["q"]
    assert len(messages["/tf"]) == q.shape[0]
    model, data = robot.model, robot.model.createData()
    for k in (0, 150, q.shape[0] - 1):  # compose every link's pose from the transforms; compare with Pinocchio
        _, _, _, message = messages["/tf"][k]
        edges = {t.child_frame_id: (t.header.frame_id, t.transform) for t in [*static, *message.transforms]}
        assert all(t.header.stamp.sec * 10**9 + t.header.stamp.nanosec == start_time_ns(path) + round(k * 1e6)
                   for t in message.transforms)

        def pose(link):
            if link not in edges:
                return pin.SE3.Identity()
            parent, transform = edges[link]
            r, p = transform.rotation, transform.translation
            return pose(parent) * pin.SE3(pin.Quaternion(r.w, r.x, r.y, r.z).matrix(), np.array([p.x, p.y, p.z]))

        pin.framesForwardKinematics(model, data, robot.pinocchio_q(q[k]))
        for link in edges:
            assert np.allclose(pose(link).homogeneous, data.oMf[model.getFrameId(link, pin.BODY)].homogeneous,
                               rtol=0, atol=1e-12), link


def test_rerun_mcap_convert_shows_the_transforms_and_the_controller_series(ur5_log, tmp_path):
    robot, outcome, path = ur5_log
    converted = tmp_path / "ur5.rrd"
    subprocess.run([sys.executable, "-m", "rerun_cli", "mcap", "convert", str(path), "-o", str(converted)],
                   check=True, capture_output=True)
    chunks = {}
    for chunk in RrdReader(converted).stream().to_chunks():
        chunks.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    children = [frame for batch in chunks["/tf"] if "Transform3D:child_frame" in batch.schema.names
                for row in batch.column("Transform3D:child_frame").to_pylist() for frame in row]
    samples = outcome.record.t.size
    assert sorted(set(children)) == sorted(TfTree.of_robot(robot).children) and len(children) == samples * robot.dof
    translations = [row for batch in chunks["/tf"] if "Transform3D:translation" in batch.schema.names
                    for row in batch.column("Transform3D:translation").to_pylist()]
    assert len(translations) == samples * robot.dof and all(len(row) == 1 and len(row[0]) == 3 for row in translations)
    assert any(path.startswith("/ur5") for path in chunks)  # the robot model from /robot_description
    rows = sorted(row for batch in chunks["/fdo_pin/fdo_ntsmc/tracking_error"] if "Scalars:scalars" in batch.schema.names
                  for row in zip(batch.column("message_log_time").cast("int64").to_pylist(),
                                 batch.column("Scalars:scalars").to_pylist()))
    signals = outcome.record.signals
    assert np.array_equal(np.array([value for _, value in rows]), signals["q"] - signals["q_ref"])


def test_second_identical_run_adds_files(logged, robot, scenario):
    _, first = logged
    before = first.mcap_path.read_bytes()
    with open_run_log(first.mcap_path.parent, robot.name, CONTROLLER) as second:
        run(robot, CONTROLLER, scenario, sinks=second.sinks)
    assert second.mcap_path != first.mcap_path and second.rrd_path != first.rrd_path
    assert first.mcap_path.read_bytes() == before
    assert read_run_log(second.mcap_path).status == "complete"


def test_a_taken_name_gets_a_suffix_and_is_left_alone(tmp_path, monkeypatch):
    monkeypatch.setattr(log_files, "log_stem", lambda robot, controller, when: "fixed")
    (tmp_path / "fixed.rrd").write_text("an earlier view")
    log = open_run_log(tmp_path, "robot", "pd")
    assert (log.mcap_path.name, log.rrd_path.name) == ("fixed-2.mcap", "fixed-2.rrd")
    assert (tmp_path / "fixed.rrd").read_text() == "an earlier view"
    assert not (tmp_path / "fixed.mcap").exists()


@pytest.mark.parametrize("interruption", [KeyboardInterrupt, RuntimeError])
def test_interrupted_run_finalizes_both_files_marked_incomplete(robot, scenario, tmp_path, interruption):
    class InterruptAt:
        def begin(self, info):
            pass

        def write(self, t, samples):  # the chunk reaching 0.6 s went to the log sinks before this one
            if t[-1] >= 0.6:
                self.last = t[-1]
                raise interruption("stop")

        def end(self, status):
            pass

    interrupt = InterruptAt()
    with pytest.raises(interruption):
        with open_run_log(tmp_path, robot.name, CONTROLLER) as log:
            run(robot, CONTROLLER, scenario, sinks=[*log.sinks, interrupt])
    record = read_run_log(log.mcap_path)
    assert record.status == f"incomplete: {interruption.__name__}"
    assert not record.truncated  # summary and footer written
    assert 0.6 <= interrupt.last and record.recovered_until_s == pytest.approx(interrupt.last)
    verify = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(log.rrd_path)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    statuses = [c.to_record_batch().column("status").to_pylist() for c in RrdReader(log.rrd_path).stream().to_chunks()
                if c.entity_path == "/__properties/fdo_pin_status"]
    assert statuses == [[[f"incomplete: {interruption.__name__}"]]]


def test_run_refused_before_it_starts_leaves_no_files(robot, scenario, tmp_path):
    with pytest.raises(FdoPinError):
        with open_run_log(tmp_path, robot.name, CONTROLLER) as log:
            run(robot, CONTROLLER, scenario, overrides={"no_such_gain": 1.0})
    assert not log.mcap_path.exists() and not log.rrd_path.exists()
    assert list(tmp_path.iterdir()) == []


def test_log_folder_under_a_regular_file_is_refused_in_one_line(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    with pytest.raises(FdoPinError) as caught:
        open_run_log(blocker / "logs", "paper_2dof", CONTROLLER)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(str(blocker / "logs")) and "is a file" in message
    with pytest.raises(FdoPinError, match="is not a folder"):
        open_run_log(blocker, "paper_2dof", CONTROLLER)
    assert blocker.read_text() == "" and list(tmp_path.iterdir()) == [blocker]


def test_log_folder_without_space_is_refused(tmp_path, monkeypatch):
    usage = log_files.shutil.disk_usage(tmp_path)
    monkeypatch.setattr(log_files.shutil, "disk_usage", lambda path: usage._replace(free=2**20))
    with pytest.raises(FdoPinError, match="1.0 MiB free"):
        open_run_log(tmp_path / "logs", "paper_2dof", CONTROLLER)
    assert list((tmp_path / "logs").iterdir()) == []


def test_log_folder_is_created_when_missing(tmp_path):
    log = open_run_log(tmp_path / "a" / "b", "paper_2dof", CONTROLLER, rrd=False)
    assert log.mcap_path.parent == tmp_path / "a" / "b" and log.rrd_path is None and len(log.sinks) == 1


def test_bulk_chunks_match_add_message_one_by_one(robot, tmp_path):
    """Chunks laid out in bulk: the very file ``Writer.add_message`` per message writes, read back alike."""
    from fdo_pin.runlog import mcap_log
    from fdo_pin.runlog.batching import BatchingSink

    scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=1.1)  # 4 whole batches + 1 part
    bulk, one_by_one = mcap_log.McapWriter(tmp_path / "bulk.mcap"), mcap_log.McapWriter(tmp_path / "single.mcap")
    one_by_one.bulk = False
    outcome = run(robot, CONTROLLER, scenario, sinks=[BatchingSink(bulk), BatchingSink(one_by_one)])
    assert bulk._bulk_chunks is not None and one_by_one._bulk_chunks is None  # both paths were taken
    assert bulk.path.read_bytes() == one_by_one.path.read_bytes()

    origin = start_time_ns(bulk.path)
    stamps = (origin + np.rint(outcome.record.t * 1e9).astype(np.int64)).tolist()
    topics = ["/clock", "/joint_states", "/reference", *(s.topic for s in signal_topics(CONTROLLER, outcome.summary["diagnostics"])),
              "/tf"]
    with open(bulk.path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        seeking = [(channel.topic, message.log_time, message.publish_time, message.sequence, message.data)
                   for _, channel, message in reader.iter_messages(log_time_order=False)]
    latched, seeking = seeking[:2], seeking[2:]  # the first chunk: /robot_description and /tf_static at t = 0
    assert [row[:4] for row in latched] == [("/robot_description", origin, origin, 0), ("/tf_static", origin, origin, 1)]
    with open(bulk.path, "rb") as stream:
        reader = make_reader(_Unseekable(stream), validate_crcs=True)
        non_seeking = [(channel.topic, message.log_time, message.publish_time, message.sequence, message.data)
                       for _, channel, message in reader.iter_messages()]
    assert latched + seeking == non_seeking
    # every sample's messages, one per topic in channel order, sample after sample (time order)
    assert [row[:4] for row in seeking] == [(topic, stamp, stamp, k) for k, stamp in enumerate(stamps)
                                            for topic in topics]
    assert {row[0]: len(row[4]) for row in seeking} == {row[0]: len(row[4]) for row in seeking[: len(topics)]}

    statistics = summary.statistics
    assert statistics.message_count == len(topics) * len(stamps) + 2
    latched_channels = {channel for channel, record in summary.channels.items() if record.topic in
                        ("/robot_description", "/tf_static")}
    assert statistics.channel_message_counts == {channel: 1 if channel in latched_channels else len(stamps)
                                                 for channel in summary.channels}
    assert (statistics.message_start_time, statistics.message_end_time) == (origin, stamps[-1])
    assert statistics.chunk_count == len(summary.chunk_indexes) == 6
    assert [(index.message_start_time, index.message_end_time) for index in summary.chunk_indexes[1:]] == [
        (stamps[start], stamps[min(start + 250, len(stamps)) - 1]) for start in range(0, len(stamps), 250)]
    assert all(set(index.message_index_offsets) == set(summary.channels) - latched_channels
               for index in summary.chunk_indexes[1:])
    assert np.array_equal(read_run_log(bulk.path).stamps_ns, np.array(stamps) - origin)  # simulation time


def test_kept_rows_grow_with_the_batch_and_write_the_same_file(robot, tmp_path):
    """A batch longer than the last one (the kept records are laid out again), one shorter, one longer:
    the file is still the one ``add_message`` writes, and reads back the run's own samples."""
    from fdo_pin.runlog import mcap_log
    from fdo_pin.runlog.batching import SampleBatch, stamps_from_seconds
    from fdo_pin.sim.simulate import MemorySink

    scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=0.023)  # 24 samples
    memory = MemorySink(scenario.steps + 1, robot.dof)
    run(robot, CONTROLLER, scenario, sinks=[memory])
    stamps = stamps_from_seconds(memory.t)
    bulk, one_by_one = mcap_log.McapWriter(tmp_path / "bulk.mcap"), mcap_log.McapWriter(tmp_path / "single.mcap")
    one_by_one.bulk = False
    for writer in (bulk, one_by_one):
        writer.open(memory.info)
        start = 0
        for size in (3, 9, 2, 10):
            rows = slice(start, start + size)
            writer.write_batch(SampleBatch(stamps[rows], {k: v[rows] for k, v in memory.signals.items()}, start))
            start += size
        writer.close("complete")
    assert start == stamps.size and bulk._bulk_chunks is not None
    assert bulk.path.read_bytes() == one_by_one.path.read_bytes()
    record = read_run_log(bulk.path)
    assert np.array_equal(record.stamps_ns, stamps) and np.array_equal(record.signals["q"], memory.signals["q"])


class _Unseekable:
    """A file read front to back only: make_reader then uses its non-seeking reader."""

    def __init__(self, stream):
        self.read = stream.read

    def seekable(self):
        return False


def test_a_writer_failing_on_the_log_thread_fails_the_run_at_its_end(robot, scenario):
    """The writers run on a background thread: what one raises there is raised by the sink's end, after
    every writer is closed, and no later batch reaches it."""
    from fdo_pin.runlog.batching import BatchingSink

    class FailsAtItsSecondBatch:
        path = Path("unused")
        batches, closed = 0, None

        def open(self, info):
            pass

        def write_batch(self, batch):
            self.batches += 1
            if self.batches == 2:
                raise FdoPinError("writer", "cannot write")

        def close(self, status):
            self.closed = status

    writer = FailsAtItsSecondBatch()
    with pytest.raises(FdoPinError, match="^writer: cannot write$"):
        run(robot, CONTROLLER, scenario, sinks=[BatchingSink(writer)])
    assert writer.batches == 2 and writer.closed == "complete"
