"""What a run log holds and where: the MCAP topics, the rerun entities that mirror them, the metadata.

Topics (ROS 2 CDR, one message per control sample, stamped with the simulation time):

* ``/joint_states`` (``sensor_msgs/msg/JointState``): position q (rad or m), velocity q̇, effort = the
  applied (saturated) torque τ (N·m or N);
* ``/reference`` (``JointState``): position q_ref, velocity q̇_ref, no effort;
* ``/controller/<name>`` (``std_msgs/msg/Float64MultiArray``, one value per joint, the dimension label
  lists the joint names): see :data:`ARRAY_TOPICS`.

The rerun ``.rrd`` uses the same names as entity paths (``/joint_states/position``, ...,
``/controller/tracking_error``), as ``rerun mcap convert`` does, so both views read alike.

Metadata records: :data:`RUN_METADATA` (written first) and :data:`STATUS_METADATA` (written at the
end; missing when the process was killed). Every value is a JSON text; see :func:`run_metadata`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import __version__

if TYPE_CHECKING:  # the log reads the run's description; it never imports the simulator or a controller
    from ..simulate import RunInfo

JOINT_STATES_TOPIC = "/joint_states"
REFERENCE_TOPIC = "/reference"
TRACKING_ERROR = "tracking_error"  # the one logged quantity that is not a simulator signal: q − q_ref

RUN_METADATA = "fdo_pin.run"
STATUS_METADATA = "fdo_pin.status"


@dataclass(frozen=True)
class ArrayTopic:
    """A per-joint ``Float64MultiArray`` topic: its name, the sample signal it carries and the unit."""

    topic: str
    signal: str  # key of the simulator's sample dict, or TRACKING_ERROR
    label: str  # short symbol used in plot legends
    unit: str


ARRAY_TOPICS = (
    ArrayTopic("/controller/desired_acceleration", "a_ref", "q̈_ref", "rad/s²"),
    ArrayTopic("/controller/tracking_error", TRACKING_ERROR, "e", "rad"),
    ArrayTopic("/controller/sliding_surface", "s", "s", "rad (NaN without a sliding surface)"),
    ArrayTopic("/controller/disturbance_estimate", "omega", "Ω", "rad/s²"),
    ArrayTopic("/controller/true_disturbance", "td", "T_d", "rad/s²"),
    ArrayTopic("/controller/torque_command", "tau_command", "τ_cmd", "N·m (before saturation)"),
    ArrayTopic("/controller/weight_norm", "weight_norm", "‖W‖", "rad/s² (observer weight norm)"),
)

# JointState topics: topic -> (position, velocity, effort) signal names (None: field left empty).
JOINT_STATE_TOPICS: dict[str, tuple[str, str, str | None]] = {
    JOINT_STATES_TOPIC: ("q", "v", "tau"),
    REFERENCE_TOPIC: ("q_ref", "v_ref", None),
}

# rerun entity -> (signal, legend symbol): the JointState fields as ``<topic>/<field>``, then the arrays.
SCALAR_ENTITIES: dict[str, tuple[str, str]] = {
    f"{JOINT_STATES_TOPIC}/position": ("q", "q"),
    f"{JOINT_STATES_TOPIC}/velocity": ("v", "q̇"),
    f"{JOINT_STATES_TOPIC}/effort": ("tau", "τ"),
    f"{REFERENCE_TOPIC}/position": ("q_ref", "q_ref"),
    f"{REFERENCE_TOPIC}/velocity": ("v_ref", "q̇_ref"),
    **{array.topic: (array.signal, array.label) for array in ARRAY_TOPICS},
}


def topic_values(signals: dict[str, np.ndarray], signal: str) -> np.ndarray:
    """The (N, n) values logged for ``signal``: a simulator signal, or q − q_ref for TRACKING_ERROR."""
    if signal == TRACKING_ERROR:
        return signals["q"] - signals["q_ref"]
    return signals[signal]


def has_observer(omega: np.ndarray) -> bool:
    """Whether a run had a disturbance observer: laws without one log Ω ≡ 0 exactly."""
    return bool(np.any(omega != 0))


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

    The robot (name, URDF path and SHA-256, sidecar, joints, locked joints), the controller and all
    its parameters, the scenario's description (seed included), and the inputs of
    :func:`fdo_pin.metrics.summarize`: dt (s), duration (s), edges (s), rms_start (s), rms_samples,
    effort_limit (N·m or N per joint). The URDF and sidecar themselves are attachments.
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
        "scenario": scenario.name,
        "scenario_description": scenario.describe(),
        "seed": scenario.seed,
        "substeps": info.substeps,
        "backend": info.backend,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "edges": scenario.edges(),
        "rms_start": scenario.rms_start,
        "rms_samples": scenario.rms_samples,
        "effort_limit": robot.effort_limit,
    }
