"""The robot's TF tree for ``/tf_static`` and ``/tf``: each URDF joint as the pose of its child link
in its parent link, from Pinocchio's model of the robot, as ``robot_state_publisher`` would publish it.

* **static** (``/tf_static``, once): the URDF's fixed joints and the joints fdo-pin locked (they do not
  move during a run either), posed by Pinocchio's forward kinematics at the locked configuration;
* **moving** (``/tf``, at every control sample): the robot's n joints. Joint i carries its child link
  ``c`` relative to its parent link ``p`` by

      ᵖT_c(q_i) = A_i · M_i(q_i) · B_i,    A_i = (ʲX_p)⁻¹ · ʲX_i,    B_i = ⁱX_c,

  with ``ʲX_i`` Pinocchio's joint placement of i in its parent joint j, ``ʲX_p`` and ``ⁱX_c`` the
  placements of the two link frames on their joints, and ``M_i`` the joint's motion: a rotation by
  q_i (rad) about its unit axis a_i (revolute, continuous) or a translation a_i q_i (m, prismatic).
  This is Pinocchio's forward kinematics along one joint, done in bulk with numpy for a batch of
  samples (tested equal to ``pin.framesForwardKinematics``); poses are translations (m) and unit
  quaternions (x, y, z, w).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from ..model.robot import Robot


def quaternion_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q of (..., 4) quaternions stored (x, y, z, w), broadcast."""
    return np.stack(_product(np.moveaxis(p, -1, 0), np.moveaxis(q, -1, 0)), -1)


def _product(p, q) -> tuple[np.ndarray, ...]:
    """p ⊗ q on quaternions given as their components (x, y, z, w), each an array (broadcast):
    (p_w q_v + q_w p_v + p_v × q_v, p_w q_w − p_v · q_v), one numpy operation per term."""
    (px, py, pz, pw), (qx, qy, qz, qw) = p, q
    return (pw * qx + qw * px + (py * qz - pz * qy), pw * qy + qw * py + (pz * qx - px * qz),
            pw * qz + qw * pz + (px * qy - py * qx), pw * qw - (px * qx + py * qy + pz * qz))


def _quaternion(placement: pin.SE3) -> np.ndarray:
    return pin.Quaternion(placement.rotation).coeffs().copy()  # (x, y, z, w)


@dataclass(frozen=True)
class TfTree:
    """The robot's link frames as a tree of parent -> child transforms (see the module docstring)."""

    static_parents: tuple[str, ...]
    static_children: tuple[str, ...]
    static_translations: np.ndarray  # (s, 3) m
    static_rotations: np.ndarray  # (s, 4) x, y, z, w
    parents: tuple[str, ...]  # moving joint i: parent link
    children: tuple[str, ...]  # moving joint i: child link
    _left_rotation: np.ndarray  # (n, 3, 3) rotation of A_i
    _left_quaternion: np.ndarray  # (n, 4)
    _left_translation: np.ndarray  # (n, 3)
    _right_quaternion: np.ndarray  # (n, 4) B_i
    _right_translation: np.ndarray  # (n, 3)
    _axes: np.ndarray  # (n, 3) unit axis a_i in joint i's frame
    _prismatic: np.ndarray  # (n,) bool

    @classmethod
    def of_robot(cls, robot: Robot) -> TfTree:
        """The tree of ``robot``: joints (parent and child links) from its URDF, placements from its model."""
        model = robot.model
        data = model.createData()
        pin.framesForwardKinematics(model, data, pin.neutral(model))  # locked joints are at their values

        def frame(link: str) -> pin.Frame:
            return model.frames[model.getFrameId(link, pin.BODY)]

        def link_pose(link: str) -> pin.SE3:
            return data.oMf[model.getFrameId(link, pin.BODY)]

        root = ElementTree.parse(robot.urdf_path).getroot()
        links = {joint.get("name"): (joint.find("parent").get("link"), joint.find("child").get("link"))
                 for joint in root.findall("joint")}
        static = [(parent, child, link_pose(parent).actInv(link_pose(child)))
                  for name, (parent, child) in links.items() if name not in robot.joint_names]
        left, right = [], []
        for index, name in enumerate(robot.joint_names):
            parent, child = links[name]
            parent_frame = frame(parent)
            if parent_frame.parentJoint != model.parents[index + 1] or frame(child).parentJoint != index + 1:
                raise ValueError(f"{robot.urdf_path}: joint {name!r} does not carry link {child!r} on {parent!r}")
            left.append(parent_frame.placement.actInv(model.jointPlacements[index + 1]))
            right.append(frame(child).placement)
        return cls(
            static_parents=tuple(parent for parent, _, _ in static),
            static_children=tuple(child for _, child, _ in static),
            static_translations=np.array([pose.translation for _, _, pose in static]).reshape(-1, 3),
            static_rotations=np.array([_quaternion(pose) for _, _, pose in static]).reshape(-1, 4),
            parents=tuple(links[name][0] for name in robot.joint_names),
            children=tuple(links[name][1] for name in robot.joint_names),
            _left_rotation=np.array([pose.rotation for pose in left]),
            _left_quaternion=np.array([_quaternion(pose) for pose in left]),
            _left_translation=np.array([pose.translation for pose in left]),
            _right_quaternion=np.array([_quaternion(pose) for pose in right]),
            _right_translation=np.array([pose.translation for pose in right]),
            _axes=np.asarray(robot.joint_axes, dtype=float),
            _prismatic=np.array([kind == "prismatic" for kind in robot.joint_kinds]),
        )

    def moving(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses of the moving joints' child links for positions ``q`` (N, n) (rad or m):
        translations (N, n, 3) in m and quaternions (N, n, 4) (x, y, z, w)."""
        q = np.asarray(q, dtype=float)
        angle = np.where(self._prismatic, 0.0, q)  # (N, n)
        slide = np.where(self._prismatic, q, 0.0)[..., None]
        axis = self._axes
        half_sine = np.sin(angle / 2)
        motion = (*(axis.T[:, None] * half_sine), np.cos(angle / 2))  # components (x, y, z, w), each (N, n)
        angle = angle[..., None]
        b = self._right_translation  # R_M b by Rodrigues: b cos θ + (a × b) sin θ + a (a · b)(1 − cos θ)
        rotated = (b * np.cos(angle) + self._axis_cross_right * np.sin(angle)
                   + self._axis_dot_right * (1 - np.cos(angle)))
        translation = self._left_translation + np.einsum("nij,Nnj->Nni", self._left_rotation, rotated + axis * slide)
        rotation = np.stack(_product(_product(self._left_quaternion.T, motion), self._right_quaternion.T), -1)
        return translation, rotation

    @functools.cached_property
    def _axis_cross_right(self) -> np.ndarray:
        """(n, 3) a_i × b_i (b_i: B_i's translation)."""
        return np.cross(self._axes, self._right_translation)

    @functools.cached_property
    def _axis_dot_right(self) -> np.ndarray:
        """(n, 3) a_i (a_i · b_i)."""
        return self._axes * np.sum(self._axes * self._right_translation, -1, keepdims=True)
