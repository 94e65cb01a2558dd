"""The view of a run: a rerun ``.rrd`` streamed to disk as the simulation goes (rerun-sdk 0.41).

What it holds (timeline ``sim_time``, a duration, = simulation time):

* ``/robot``: the robot from its URDF (visual geometry; meshes resolved as in
  :mod:`fdo_pin.runlog.view_urdf`), animated by the logged q: one ``Transform3D`` column per joint
  under ``/robot/joint_transforms/<joint>`` (rerun's URDF joint kinematics between the link
  frames), locked joints static at their locked value;
* ``/reference_pose``: the same robot as a translucent ghost (frames prefixed ``reference/``, its
  base attached to the robot's base) posed by q_ref;
* one ``Scalars`` entity per logged quantity, named like the MCAP topics
  (:func:`fdo_pin.runlog.schema.scalar_entities`), each with one series per joint (legend: symbol
  and joint; joint i in the same colour everywhere), except the command τ_cmd: it is drawn as the
  drive can apply it, ``<τ_cmd topic>/clipped`` = clip(τ_cmd, −τ_max, τ_max), with a ``SeriesPoints``
  marker entity per joint, ``<τ_cmd topic>/beyond_limit/<joint>``, at the samples where |τ_cmd| >
  τ_max (value ±τ_max); the command as computed is in the MCAP;
* recording properties ``fdo_pin`` (the run's metadata, JSON texts) and, at the end,
  ``fdo_pin_status`` (``complete`` / ``stopped: ...`` / ``incomplete: ...``);
* a default blueprint (:func:`default_blueprint`): the 3D view, its camera framing the robot
  (:func:`camera`), beside plots of tracking error, torque (applied and commanded within the
  limits), disturbance vs estimate, and the controller's other signals, on the ``sim_time`` timeline.

Data is sent in columns, a batch at a time, the robot, its ghost and every series with one time
column; rerun writes it to the file from a background thread.
"""

from __future__ import annotations

import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.urdf import UrdfTree

from .batching import SampleBatch
from .schema import (
    CONTROLLER_TORQUE,
    TAU_COMMAND,
    TRACKING_ERROR,
    SignalTopic,
    encode_metadata,
    run_metadata,
    scalar_entities,
    signal_topics,
    topic_values,
)
from .tf_tree import quaternion_product
from .view_urdf import write_view_urdfs

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..sim.simulate import RunInfo

APPLICATION_ID = "fdo-pin"
TIMELINE = "sim_time"
ROBOT_ENTITY = "/robot"  # one path part: rerun escapes a URDF prefix into a single part
GHOST_ENTITY = "/reference_pose"
GHOST_FRAME_PREFIX = "reference/"
RUN_PROPERTY = "fdo_pin"
STATUS_PROPERTY = "fdo_pin_status"


def link_bounds(robot: Robot, samples: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (m, base frame) of the box holding every link frame's origin, by
    Pinocchio's forward kinematics at q = 0 and at ``samples`` random configurations within the limits."""
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(0)
    bodies = [index for index, frame in enumerate(model.frames) if frame.type == pin.FrameType.BODY]
    points = []
    for q in [np.zeros(robot.dof)] + [robot.sample_configuration(rng) for _ in range(samples)]:
        pin.framesForwardKinematics(model, data, robot.pinocchio_q(q))
        points += [data.oMf[index].translation.copy() for index in bodies]  # oMf is overwritten by the next call
    return np.min(points, axis=0), np.max(points, axis=0)


def camera(bounds: tuple[np.ndarray, np.ndarray]) -> rrb.EyeControls3D:
    """An orbiting camera looking at the centre of ``bounds`` from outside it, z up: at 2.5 bounding-sphere
    radii (at least 0.3 m) along a diagonal from the front right, so that the whole box is in view."""
    low, high = (np.asarray(corner, dtype=float) for corner in bounds)
    center, radius = (low + high) / 2, max(float(np.linalg.norm(high - low)) / 2, 0.3)
    direction = np.array([1.0, -1.0, 0.6]) / np.linalg.norm([1.0, -1.0, 0.6])
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=center + 2.5 * radius * direction,
                             look_target=center, eye_up=(0.0, 0.0, 1.0))


@dataclass(frozen=True)
class RobotView:
    """What the viewer needs of a robot: its URDF text and folder, joint order, locked joints, and the
    box its links occupy (:func:`link_bounds`) for the camera."""

    name: str
    urdf_text: str
    urdf_dir: Path | None  # for relative mesh paths; None if unknown
    joint_names: tuple[str, ...]
    bounds: tuple[np.ndarray, np.ndarray]  # m
    locked: dict[str, float] = field(default_factory=dict)  # joint -> rad or m

    @classmethod
    def of_robot(cls, robot: Robot, urdf_dir: Path | None = None) -> RobotView:
        """The view of a loaded :class:`~fdo_pin.model.robot.Robot` (meshes relative to ``urdf_dir``, default
        the URDF's folder)."""
        return cls(robot.name, robot.urdf_path.read_text(encoding="utf-8"), urdf_dir or robot.urdf_path.parent,
                   tuple(robot.joint_names), link_bounds(robot), dict(robot.locked))


PAIRED_SIGNALS = {TAU_COMMAND, CONTROLLER_TORQUE, "omega"}  # drawn with τ and T_d; every other declared signal gets its own plot
CLIPPED = "clipped"  # under τ_cmd's entity: the command within ±τ_max, as the torque plot draws it
BEYOND_LIMIT = "beyond_limit"  # under τ_cmd's entity, one entity per joint: the samples where the command was clipped
# one colour per joint (joint i alike in every plot), RGB
JOINT_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def joint_colors(count: int) -> list[tuple[int, int, int]]:
    """:data:`JOINT_COLORS` for ``count`` joints, cycled."""
    return [JOINT_COLORS[i % len(JOINT_COLORS)] for i in range(count)]


def default_blueprint(view: RobotView, topics: tuple[SignalTopic, ...]) -> rrb.Blueprint:
    """The 3D view, framing the robot, beside plots of tracking error, torque, disturbance vs estimate,
    and one plot per other signal the controller declares (``topics``); the time axis is
    :data:`TIMELINE`, seconds from the run's start.

    The torque plot shows the applied τ and the command τ_cmd clipped to ±τ_max, with a marker
    wherever the command was clipped, so that its y axis spans the torque the drive applied. The
    legends are hidden (the view's Legend setting shows them, top left): one entry per joint and
    series is taller than a plot beside the 3D view and would cover the curves; hovering a curve names it.
    """
    by_signal = {topic.signal: topic for topic in topics}
    legend = rrb.PlotLegend(corner=rrb.Corner2D.LeftTop, visible=False)
    own = [rrb.TimeSeriesView(name=f"{topic.label} ({topic.unit})", origin=topic.topic, plot_legend=legend)
           for topic in topics[3:] if topic.signal not in PAIRED_SIGNALS]  # after the plant's three
    command = by_signal[TAU_COMMAND].topic
    torque = rrb.TimeSeriesView(
        name="torque: applied τ, commanded τ_cmd within ±τ_max, × where clipped (N·m)", origin="/",
        contents=["/joint_states/effort", f"{command}/{CLIPPED}", f"{command}/{BEYOND_LIMIT}/**",
                  *(by_signal[s].topic for s in (CONTROLLER_TORQUE,) if s in by_signal)],
        plot_legend=legend)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name=f"{view.name}: robot, reference ghost", origin="/",
                              contents=[f"{ROBOT_ENTITY}/**", f"{GHOST_ENTITY}/**"], eye_controls=camera(view.bounds)),
            rrb.Vertical(
                rrb.TimeSeriesView(name="tracking error e = q − q_ref (rad)", origin=by_signal[TRACKING_ERROR].topic,
                                   plot_legend=legend),
                torque,
                rrb.TimeSeriesView(name="disturbance T_d vs estimate Ω (rad/s²)", origin="/", contents=[
                    by_signal["td"].topic, *(by_signal[s].topic for s in ("omega",) if s in by_signal)],
                    plot_legend=legend),
                *own,
            ),
        ),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed", play_state="paused"),  # drawn when something changes
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _axis_quaternions(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w) of rotations by ``angles`` (N,) (rad) about the unit ``axis`` (3,)."""
    half = angles[:, None] / 2
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=1)


_X, _Y, _Z = np.eye(3)


class _MovingJoint:
    """One moving URDF joint of a tree and its transform as rerun logs it (child link in parent link):
    origin (xyz, rpy) then the motion, T = T_origin · R(axis, θ) for a revolute or continuous joint,
    T_origin · translation(axis d) for a prismatic one; the frame names (the tree's ``frame_prefix``
    before the link names) are built once per send as Arrow columns."""

    def __init__(self, joint, entity: str, frame_prefix: str = "") -> None:
        self.path = f"{entity}/joint_transforms/{joint.name}"
        self.prismatic = joint.joint_type == "prismatic"
        axis = np.asarray(joint.axis, dtype=float)
        self.axis = axis / np.linalg.norm(axis)
        roll, pitch, yaw = joint.origin_rpy  # fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)
        self.origin_rotation = quaternion_product(
            quaternion_product(_axis_quaternions(_Z, np.array([yaw])), _axis_quaternions(_Y, np.array([pitch]))),
            _axis_quaternions(_X, np.array([roll])))[0]
        self.origin_translation = np.asarray(joint.origin_xyz, dtype=float)
        # the rotation's quaternion is linear in (sin θ/2, cos θ/2): q_origin ⊗ (a sin θ/2, cos θ/2)
        # = sin θ/2 · (q_origin ⊗ (a, 0)) + cos θ/2 · q_origin
        self.sine_rotation = quaternion_product(self.origin_rotation, np.append(self.axis, 0.0))
        self.frames = (frame_prefix + joint.parent_link, frame_prefix + joint.child_link)

    def columns(self, values: np.ndarray) -> rr.ComponentColumnList:
        """Transform3D columns (translation, quaternion, parent and child frame) at the (N,) joint ``values``
        (rad or m)."""
        count = values.size
        if self.prismatic:
            rotation = np.broadcast_to(self.origin_rotation, (count, 4))
            # v rotated by the unit quaternion (u, w): v + 2w (u × v) + 2 u × (u × v)
            u, w = self.origin_rotation[:3], self.origin_rotation[3]
            offset = self.axis + 2 * w * np.cross(u, self.axis) + 2 * np.cross(u, np.cross(u, self.axis))
            translation = self.origin_translation + values[:, None] * offset
        else:
            half = values / 2
            rotation = np.multiply.outer(np.sin(half), self.sine_rotation)
            rotation += np.multiply.outer(np.cos(half), self.origin_rotation)
            translation = np.broadcast_to(self.origin_translation, (count, 3))
        parent, child = (pa.repeat(pa.scalar(frame, pa.utf8()), count) for frame in self.frames)
        return rr.Transform3D.columns(translation=translation, quaternion=rotation, parent_frame=parent,
                                      child_frame=child)


class _Model:
    """One URDF tree in the recording (the robot or its ghost) and the joints that move it."""

    def __init__(self, tree: UrdfTree, entity: str, view: RobotView, frame_prefix: str = "") -> None:
        self.entity = entity
        self.moving = [(index, _MovingJoint(tree.get_joint_by_name(name), entity, frame_prefix))
                       for index, name in enumerate(view.joint_names)]
        self.locked = [(tree.get_joint_by_name(name), value) for name, value in view.locked.items()]

    def log_static(self, stream: rr.RecordingStream) -> None:
        """Pose each locked joint at its locked value (rad or m) for the whole recording."""
        for joint, value in self.locked:
            stream.log(f"{self.entity}/locked_joints/{joint.name}", joint.compute_transform(value, clamp=False),
                       static=True)

    def send(self, stream: rr.RecordingStream, time: rr.TimeColumn, positions: np.ndarray) -> None:
        """One Transform3D column per moving joint for the (B, n) ``positions`` (rad or m) at ``time``."""
        for index, joint in self.moving:
            stream.send_columns(joint.path, indexes=[time], columns=joint.columns(positions[:, index]))


SEND_SPAN_S = 5.0  # simulation time gathered per send (memory stays bounded by it; rerun costs per call)
# rerun's flush can wait forever when its file writer died (a full disk); bounded, it raises instead
FLUSH_TIMEOUT_S = 60.0


class RerunWriter:
    """Writes one run's ``.rrd`` at ``path`` (a :class:`~fdo_pin.runlog.batching.BatchWriter`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stream: rr.RecordingStream | None = None
        self._models: list[_Model] = []
        self._pending: list[SampleBatch] = []  # batches not yet sent: rerun's cost is per call, not per row

    def open(self, info: RunInfo) -> None:
        """Start the recording for a live run."""
        self.start(RobotView.of_robot(info.robot), run_metadata(info))

    def start(self, view: RobotView, metadata: dict[str, object]) -> None:
        """Open the file, send the blueprint, the run's metadata and both robot models."""
        topics = signal_topics(metadata["controller"], metadata["diagnostics"])
        command = next(topic for topic in topics if topic.signal == TAU_COMMAND)
        self._entities = {entity: item for entity, item in scalar_entities(topics).items() if item[0] != TAU_COMMAND}
        self._command = f"{command.topic}/{CLIPPED}"
        self._beyond = [f"{command.topic}/{BEYOND_LIMIT}/{joint}" for joint in view.joint_names]
        self._limit = np.asarray(metadata["effort_limit"], dtype=float)
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        stream.save(self.path, default_blueprint=default_blueprint(view, topics))
        self._stream = stream
        stream.send_property(RUN_PROPERTY, rr.AnyValues(**encode_metadata(metadata)))
        with tempfile.TemporaryDirectory(prefix="fdo-pin-view-") as folder:
            robot_urdf, ghost_urdf = write_view_urdfs(view.urdf_text, view.urdf_dir, Path(folder), view.name)
            robot = UrdfTree.from_file_path(robot_urdf, ROBOT_ENTITY.lstrip("/"),
                                            static_transform_entity_path=f"{ROBOT_ENTITY}/tf_static")
            ghost = UrdfTree.from_file_path(ghost_urdf, GHOST_ENTITY.lstrip("/"), frame_prefix=GHOST_FRAME_PREFIX,
                                            static_transform_entity_path=f"{GHOST_ENTITY}/tf_static")
            robot.log_urdf_to_recording(stream)
            ghost.log_urdf_to_recording(stream)
        root = robot.root_link().name
        stream.log(f"{GHOST_ENTITY}/attached_to_robot_base",
                   rr.Transform3D(parent_frame=root, child_frame=GHOST_FRAME_PREFIX + root), static=True)
        self._models = [_Model(robot, ROBOT_ENTITY, view), _Model(ghost, GHOST_ENTITY, view, GHOST_FRAME_PREFIX)]
        for model in self._models:
            model.log_static(stream)
        colors = joint_colors(len(view.joint_names))
        for entity, (_, symbol) in self._entities.items():
            stream.log(entity, rr.SeriesLines(names=[f"{symbol} {joint}" for joint in view.joint_names], colors=colors),
                       static=True)
        stream.log(self._command, rr.SeriesLines(names=[f"{command.label} {joint}" for joint in view.joint_names],
                                                 colors=colors, widths=0.75), static=True)
        for entity, joint, color in zip(self._beyond, view.joint_names, colors):
            stream.log(entity, rr.SeriesPoints(names=[f"{command.label} clipped {joint}"], colors=[color],
                                               markers=["cross"], marker_sizes=[3.0]), static=True)

    def write_batch(self, batch: SampleBatch) -> None:
        """Queue the batch; send the queue once it spans :data:`SEND_SPAN_S` of simulation time."""
        self._pending.append(batch)
        span_ns = self._pending[-1].stamps_ns[-1] - self._pending[0].stamps_ns[0]
        if span_ns >= SEND_SPAN_S * 1e9:
            self._send_pending()

    def _send_pending(self) -> None:
        if not self._pending:
            return
        batches, self._pending = self._pending, []
        self._send(SampleBatch(
            np.concatenate([b.stamps_ns for b in batches]),
            {name: np.concatenate([b.signals[name] for b in batches]) for name in batches[0].signals},
            batches[0].first_index,
        ))

    def _send(self, batch: SampleBatch) -> None:
        """Both poses as joint-transform columns, every quantity as a Scalars column."""
        stream, signals = self._stream, batch.signals
        nanoseconds = batch.stamps_ns.astype("timedelta64[ns]")
        time = rr.TimeColumn(TIMELINE, duration=nanoseconds)
        robot, ghost = self._models
        robot.send(stream, time, signals["q"])
        ghost.send(stream, time, signals["q_ref"])
        for entity, (signal, _) in self._entities.items():
            values = topic_values(signals, signal)
            stream.send_columns(entity, indexes=[time], columns=rr.Scalars.columns(scalars=values))
        command = signals[TAU_COMMAND]
        clipped = np.clip(command, -self._limit, self._limit)
        stream.send_columns(self._command, indexes=[time], columns=rr.Scalars.columns(scalars=clipped))
        for index, entity in enumerate(self._beyond):
            rows = np.flatnonzero(np.abs(command[:, index]) > self._limit[index])
            if rows.size:
                stream.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=nanoseconds[rows])],
                                    columns=rr.Scalars.columns(scalars=clipped[rows, index]))

    def close(self, status: str) -> None:
        """Record the run's status and finish the file (footer included)."""
        if self._stream is None:
            return
        self._send_pending()
        self._stream.send_property(STATUS_PROPERTY, rr.AnyValues(status=status))
        self._stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self._stream.disconnect()
        self._stream = None
