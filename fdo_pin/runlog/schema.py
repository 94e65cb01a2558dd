"""What a run log holds and where: the MCAP topics, the rerun entities that mirror them, the metadata.

Topics (ROS 2 CDR; every channel carries the ``offered_qos_profiles`` of the ROS 2 MCAP profile,
written as rosbag2 writes them, :func:`offered_qos_profiles`). Every log time, publish time and
header stamp is the run's start as UTC wall-clock time (``start_time_ns`` in the run metadata) plus
the simulation time, so that Foxglove, rerun and ROS 2 tools show when the run was made; readers
subtract ``start_time_ns`` and work in simulation time (a log without it started at 0):

* ``/clock`` (``rosgraph_msgs/msg/Clock``, every sample): the same time, for tools that play a bag
  with ``use_sim_time``;

* ``/robot_description`` (``std_msgs/msg/String``, once, at t = 0): the URDF text, latched the ROS 2
  way (transient-local durability, depth 1, as ``robot_state_publisher`` offers it);
* ``/tf_static`` (``tf2_msgs/msg/TFMessage``, once, latched): fixed and locked joints, parent link ->
  child link; ``/tf`` (``TFMessage``, every sample): the moving joints (:mod:`.tf_tree`), so
  Foxglove's 3D panel and ``rerun mcap convert`` draw the robot from the MCAP alone;
* ``/joint_states`` (``sensor_msgs/msg/JointState``, every sample): position q (rad or m), velocity
  q̇, effort = the applied (saturated) torque τ (N·m or N);
* ``/reference`` (``JointState``): position q_ref, velocity q̇_ref, no effort;
* ``/fdo_pin/<controller>/<name>`` (``std_msgs/msg/Float64MultiArray``, every sample; ``<controller>``
  the registry name as a ROS 2 name, :func:`controller_namespace`): one value per joint in ``data``,
  in the topic's unit; ``layout.dim[0]`` is the joint axis (``label``: the joint names, comma
  separated, :func:`joint_label`; size = stride = n), and the channel metadata says what the values
  are (``signal``, ``unit``, ``label``: the legend symbol). The topics are the plant's
  :data:`PLANT_TOPICS`, then one per signal the controller declares (:func:`signal_topics`, from
  the run metadata's ``diagnostics``, so a new law's signals reach the log, the reader and the rrd
  with no edit here). A Float64MultiArray has no header: a sample's time is its log time.

The rerun ``.rrd`` names its entities alike: ``/joint_states/position``, ... (as ``rerun mcap
convert`` names a JointState's fields) and ``/fdo_pin/<controller>/<name>``.

Metadata records: :data:`RUN_METADATA` (written first) and :data:`STATUS_METADATA` (written at the
end; missing when the process was killed). Every value is a JSON text; see :func:`run_metadata`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import __version__
from ..errors import FdoPinError

if TYPE_CHECKING:  # the log reads the run's description; it never imports the simulator or a controller
    from ..sim.simulate import RunInfo

JOINT_STATES_TOPIC = "/joint_states"
REFERENCE_TOPIC = "/reference"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
CLOCK_TOPIC = "/clock"
TRACKING_ERROR = "tracking_error"  # the one logged quantity that is not a simulator signal: q − q_ref

RUN_METADATA = "fdo_pin.run"
STATUS_METADATA = "fdo_pin.status"
TAU_COMMAND = "tau_command"  # the signal every controller declares; saturated_fraction is computed from it
CONTROLLER_TORQUE = "tau_controller"  # an open-loop replay's step torque beside the recorded one (runlog.openloop)


@dataclass(frozen=True)
class SignalTopic:
    """A per-joint signal topic (Float64MultiArray, one value per joint): topic, sample signal, legend
    symbol, unit."""

    topic: str  # /fdo_pin/<controller>/<name> (in PLANT_TOPICS: <name> alone)
    signal: str  # key of the simulator's sample dict, or TRACKING_ERROR
    label: str  # short symbol used in plot legends
    unit: str


PLANT_TOPICS = (  # topic names relative to the controller's namespace
    SignalTopic("desired_acceleration", "a_ref", "q̈_ref", "rad/s²"),
    SignalTopic("tracking_error", TRACKING_ERROR, "e", "rad"),
    SignalTopic("true_disturbance", "td", "T_d", "rad/s²"),
)
NAMESPACE = "/fdo_pin"


def controller_namespace(controller: str) -> str:
    """``/fdo_pin/<controller>``: the registry name as a ROS 2 topic name part, each character other than
    a letter, a digit or ``_`` written ``_`` (``fdo-ntsmc`` -> ``/fdo_pin/fdo_ntsmc``), and a name that
    starts with a digit prefixed with ``_``."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", controller)
    return f"{NAMESPACE}/{'_' if name[:1].isdigit() else ''}{name}"


def signal_topics(controller: str, diagnostics: list[dict]) -> tuple[SignalTopic, ...]:
    """:data:`PLANT_TOPICS`, then one topic per declared diagnostic (the ``diagnostics`` list of
    :func:`run_metadata`: name, unit, doc, label, topic), each under :func:`controller_namespace`."""
    namespace = controller_namespace(controller)
    declared = tuple(SignalTopic(d["topic"], d["name"], d["label"], d["unit"]) for d in diagnostics)
    return tuple(dataclasses.replace(topic, topic=f"{namespace}/{topic.topic}") for topic in PLANT_TOPICS + declared)


def joint_label(joint_names: Sequence[str]) -> str:
    """``layout.dim[0].label`` of a signal topic: the joint names in column order, comma separated."""
    return ",".join(joint_names)


def scalar_entities(topics: tuple[SignalTopic, ...]) -> dict[str, tuple[str, str]]:
    """rerun entity -> (signal, legend symbol): each JointState field as ``<topic>/<field>``, each signal
    topic as itself."""
    return {**JOINT_STATE_ENTITIES, **{topic.topic: (topic.signal, topic.label) for topic in topics}}

# JointState topics: topic -> (position, velocity, effort) signal names (None: field left empty).
JOINT_STATE_TOPICS: dict[str, tuple[str, str, str | None]] = {
    JOINT_STATES_TOPIC: ("q", "v", "tau"),
    REFERENCE_TOPIC: ("q_ref", "v_ref", None),
}

JOINT_STATE_ENTITIES: dict[str, tuple[str, str]] = {
    f"{JOINT_STATES_TOPIC}/position": ("q", "q"),
    f"{JOINT_STATES_TOPIC}/velocity": ("v", "q̇"),
    f"{JOINT_STATES_TOPIC}/effort": ("tau", "τ"),
    f"{REFERENCE_TOPIC}/position": ("q_ref", "q_ref"),
    f"{REFERENCE_TOPIC}/velocity": ("v_ref", "q̇_ref"),
}

# MCAP channel -> (durability, history depth) it is offered with: latched topics keep their one
# message for late subscribers (transient local, as robot_state_publisher and tf2's static
# broadcaster offer them); the streams are volatile with tf2's and rclcpp's usual depths.
LATCHED, VOLATILE = "transient_local", "volatile"


def offered_qos_profiles(durability: str, depth: int) -> str:
    """The ``offered_qos_profiles`` channel metadata of the ROS 2 MCAP profile, as rosbag2 writes it.

    One reliable keep-last publisher of the given durability (``transient_local`` or ``volatile``) and
    history depth, every duration infinite (``RMW_DURATION_INFINITE``), in the YAML of rosbag2's
    storage (``rosbag2_storage/qos.cpp``, policy names as strings, bag format version ≥ 9).
    """
    infinite = "\n    sec: 9223372036\n    nsec: 854775807"
    return (f"- history: keep_last\n  depth: {depth}\n  reliability: reliable\n  durability: {durability}\n"
            f"  deadline:{infinite}\n  lifespan:{infinite}\n  liveliness: automatic\n"
            f"  liveliness_lease_duration:{infinite}\n  avoid_ros_namespace_conventions: false")


def topic_values(signals: dict[str, np.ndarray], signal: str) -> np.ndarray:
    """The (N, n) values logged for ``signal``: a simulator signal, or q − q_ref for TRACKING_ERROR."""
    if signal == TRACKING_ERROR:
        return signals["q"] - signals["q_ref"]
    return signals[signal]


def sha256_hex(data: bytes) -> str:
    """SHA-256 of ``data`` as 64 hex digits."""
    return hashlib.sha256(data).hexdigest()


def _plain(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON data")


def encode_metadata(values: dict[str, object]) -> dict[str, str]:
    """MCAP metadata strings: each value as JSON (floats exact; ``inf`` as ``Infinity``)."""
    return {key: json.dumps(value, default=_plain) for key, value in values.items()}


def decode_metadata(strings: dict[str, str]) -> dict[str, object]:
    """Inverse of :func:`encode_metadata`."""
    return {key: json.loads(text) for key, text in strings.items()}


def run_metadata(info: RunInfo) -> dict[str, object]:
    """Everything a log needs to be understood and summarized without the simulator.

    The robot (name, URDF path and SHA-256, sidecar, joints, locked joints), the plant that
    simulated it (``native``, ``pinocchio``, ``mujoco``) and the controller step's backend, the controller, all
    its parameters and the signals it declares (``diagnostics``: name, unit, doc, label, topic —
    the log's ``/fdo_pin/<controller>/*`` topics follow from them), the scenario's description (seed included), and the inputs of
    :func:`fdo_pin.sim.metrics.summarize`: dt (s), duration (s), edges (s), rms_start (s), rms_samples,
    effort_limit (N·m or N per joint); and ``start_time_ns``, the logs' time origin (UTC, ns since the
    Unix epoch). The URDF and sidecar themselves are attachments.
    """
    robot, scenario = info.robot, info.scenario
    sidecar = robot.sidecar_path
    return {
        "fdo_pin_version": __version__,
        "robot": robot.name,
        "urdf_path": str(robot.urdf_path),
        "urdf_attachment": robot.urdf_path.name,
        "urdf_sha256": sha256_hex(robot.urdf_path.read_bytes()),
        "sidecar_path": None if sidecar is None else str(sidecar),
        "sidecar_attachment": None if sidecar is None else sidecar.name,
        "sidecar_sha256": None if sidecar is None else sha256_hex(sidecar.read_bytes()),
        "joints": list(robot.joint_names),
        "locked": dict(robot.locked),
        "controller": info.controller,
        "parameters": info.parameters,
        "diagnostics": [dataclasses.asdict(signal) for signal in info.diagnostics],
        "scenario": scenario.name,
        "scenario_description": scenario.describe(),
        "seed": scenario.seed,
        "substeps": info.substeps,
        "plant": info.plant,
        "backend": info.backend,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "edges": scenario.edges(),
        "rms_start": scenario.rms_start,
        "rms_samples": scenario.rms_samples,
        "effort_limit": robot.effort_limit,
        "start_time_ns": info.start_time_ns,
    }


MAX_START_TIME_NS = (2**31 - 1) * 10**9  # a header stamp's seconds are an int32 (builtin_interfaces/Time)
MAX_RMS_SAMPLES = 10**6  # bound on the interpolated RMS window a log may ask for (the paper's: 641)
DIAGNOSTIC_FIELDS = ("name", "unit", "doc", "label", "topic")  # fdo_pin.signals.Signal, as run_metadata writes it


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite(value: object) -> bool:
    return _is_number(value) and np.isfinite(value)


def check_run_metadata(values: dict[str, object], source: object) -> None:
    """Refuse, in one line naming ``source`` and the field, a decoded :data:`RUN_METADATA` record that
    lacks a field the reader, ``report`` or ``replay`` uses, or holds one of the wrong kind: a
    non-string name, ``dt`` that is not a finite number of seconds of at least 1 ns (the stamps'
    resolution), a ``duration`` that is not finite and positive, ``edges`` that are not finite
    numbers, ``rms_start`` / ``rms_samples`` out of range, an ``effort_limit`` that does not give one
    positive limit (inf: none) per joint, malformed ``locked``, ``parameters`` or ``diagnostics``
    (which must declare :data:`TAU_COMMAND` and no name or topic twice, nor a plant signal's).

    A record that passed its checksum can still fail here: the checksum is no secret, and a log
    written before fdo-pin sealed its metadata has none.
    """

    def refuse(key: str, problem: str) -> None:
        got = repr(values[key])
        got = got if len(got) <= 60 else got[:56] + " ..."
        raise FdoPinError(source, f"metadata {RUN_METADATA!r}: {key!r} {problem} (got {got}); the log is corrupted")

    required = ("fdo_pin_version", "robot", "urdf_path", "urdf_attachment", "joints", "locked", "controller",
                "parameters", "diagnostics", "scenario", "dt", "duration", "edges", "rms_start", "rms_samples",
                "effort_limit")
    missing = [key for key in required if key not in values]
    if missing:
        raise FdoPinError(source, f"metadata {RUN_METADATA!r} has no {', '.join(map(repr, missing))}: the log is "
                                  "corrupted or not an fdo-pin run log")
    for key in ("fdo_pin_version", "robot", "urdf_path", "urdf_attachment", "controller", "scenario"):
        if not isinstance(values[key], str) or not values[key]:
            refuse(key, "must be a non-empty string")
    joints = values["joints"]
    if (not isinstance(joints, list) or not joints or not all(isinstance(j, str) and j for j in joints)
            or len(set(joints)) != len(joints)):
        refuse("joints", "must be a list of distinct joint names")
    if not _finite(values["dt"]) or values["dt"] < 1e-9:
        refuse("dt", "must be a finite number of seconds, at least 1 ns")
    if not _finite(values["duration"]) or values["duration"] <= 0:
        refuse("duration", "must be a finite positive number of seconds")
    if not isinstance(values["edges"], list) or not all(_finite(edge) for edge in values["edges"]):
        refuse("edges", "must be a list of finite times (s)")
    if not _finite(values["rms_start"]) or values["rms_start"] < 0:
        refuse("rms_start", "must be a finite time (s), not negative")
    samples = values["rms_samples"]
    if samples is not None and (not isinstance(samples, int) or isinstance(samples, bool)
                                or not 1 <= samples <= MAX_RMS_SAMPLES):
        refuse("rms_samples", f"must be null or a whole number from 1 to {MAX_RMS_SAMPLES}")
    limits = values["effort_limit"]
    if (not isinstance(limits, list) or len(limits) != len(joints)
            or not all(_is_number(limit) and limit > 0 for limit in limits)):
        refuse("effort_limit", f"must give one positive limit (or Infinity) for each of the {len(joints)} joints")
    locked = values["locked"]
    if not isinstance(locked, dict) or not all(isinstance(name, str) and _finite(value) for name, value in locked.items()):
        refuse("locked", "must map joint names to finite positions")
    parameters = values["parameters"]
    if not isinstance(parameters, dict) or not all(
            isinstance(name, str) and isinstance(value, list) and all(_is_number(v) for v in value)
            for name, value in parameters.items()):
        refuse("parameters", "must map parameter names to lists of numbers")
    origin = values.get("start_time_ns", 0)  # absent from logs written before fdo-pin stamped UTC times
    if not isinstance(origin, int) or isinstance(origin, bool) or not 0 <= origin < MAX_START_TIME_NS:
        refuse("start_time_ns", f"must be a whole number of ns from 0 to {MAX_START_TIME_NS}")
    for key in ("plant", "backend"):  # absent from logs written before fdo-pin recorded them
        if key in values and values[key] is not None and (not isinstance(values[key], str) or not values[key]):
            refuse(key, "must be a non-empty string")
    _check_diagnostics(values["diagnostics"], refuse)


def _check_diagnostics(diagnostics: object, refuse) -> None:
    """The ``diagnostics`` list of :func:`run_metadata` (see :func:`check_run_metadata`)."""
    if not isinstance(diagnostics, list) or not all(
            isinstance(d, dict) and all(isinstance(d.get(key), str) and d[key] for key in ("name", "topic"))
            and all(isinstance(d.get(key), str) for key in DIAGNOSTIC_FIELDS) for d in diagnostics):
        refuse("diagnostics", f"must be a list of signals, each with the strings {', '.join(DIAGNOSTIC_FIELDS)}")
    names = [d["name"] for d in diagnostics]
    topics = [d["topic"] for d in diagnostics]
    plant_names = {name for names_ in JOINT_STATE_TOPICS.values() for name in names_ if name} | {
        t.signal for t in PLANT_TOPICS}
    plant_topics = {t.topic for t in PLANT_TOPICS}
    if len(set(names)) != len(names) or len(set(topics)) != len(topics) or plant_names & set(names) or (
            plant_topics & set(topics)):
        refuse("diagnostics", "must name each signal and topic once, none of them the plant's")
    if TAU_COMMAND not in names:
        refuse("diagnostics", f"must declare {TAU_COMMAND!r}, as every controller does")
