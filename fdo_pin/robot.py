"""Load a URDF into a validated, fixed-base Pinocchio model with n one-DOF joints.

A *target* is a URDF path or a name from :data:`fdo_pin.catalog.CATALOG`. Loading:

1. checks the file and its XML (Pinocchio accepts several invalid models silently);
2. builds the Pinocchio model with urdfdom's stderr noise captured, never shown;
3. locks joints by name: with a *chain* ``(base_link, tip_link)`` every movable joint off the path
   from the base link down to the tip link (mimic joints included) at 0 clipped into its limits,
   then the catalog's defaults, the sidecar ``[lock]`` and the caller's locks override;
4. applies the sidecar (armature, friction, limit overrides) and checks that M(q) is positive
   definite.

Coordinates: fdo-pin uses one coordinate per joint, ``q ∈ R^n`` (rad or m). A continuous joint is
an angle here; Pinocchio stores it as (cos θ, sin θ), and :meth:`Robot.pinocchio_q` maps between.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import xml.etree.ElementTree as ElementTree
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from .catalog import CATALOG
from .errors import FdoPinError
from .sidecar import Sidecar, load_sidecar, sidecar_path_for

SUPPORTED_URDF_JOINTS = {"revolute", "continuous", "prismatic", "fixed"}

# Pinocchio joint model -> fdo-pin joint kind. Anything else is refused.
_JOINT_KINDS = {
    **{f"JointModelR{axis}": "revolute" for axis in "XYZ"},
    "JointModelRevoluteUnaligned": "revolute",
    **{f"JointModelRUB{axis}": "continuous" for axis in "XYZ"},
    "JointModelRevoluteUnboundedUnaligned": "continuous",
    **{f"JointModelP{axis}": "prismatic" for axis in "XYZ"},
    "JointModelPrismaticUnaligned": "prismatic",
}


@dataclass(frozen=True, eq=False)
class Robot:
    """A validated fixed-base arm: the nominal Pinocchio model plus what URDF cannot say.

    Arrays are per joint, length ``dof``, SI units (rad or m; N·m or N).
    Unbounded limits are ``inf``.
    """

    name: str
    urdf_path: Path
    sidecar_path: Path | None
    model: pin.Model
    joint_names: tuple[str, ...]
    joint_kinds: tuple[str, ...]  # "revolute" | "continuous" | "prismatic"
    joint_axes: np.ndarray  # (dof, 3) unit axis in the joint frame
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    armature: np.ndarray
    viscous_friction: np.ndarray
    coulomb_friction: np.ndarray
    locked: dict[str, float] = field(default_factory=dict)
    controller_defaults: dict = field(default_factory=dict)
    chain: tuple[str, str] | None = None  # (base link, tip link) the arm was picked by, if any

    @property
    def dof(self) -> int:
        """Number of joint coordinates n (= Pinocchio's nv)."""
        return self.model.nv

    @property
    def link_masses(self) -> dict[str, float]:
        """Mass (kg) moved by each joint's body, after fixed links are merged into it."""
        return {self.joint_names[i]: float(self.model.inertias[i + 1].mass) for i in range(self.dof)}

    def pinocchio_q(self, q: np.ndarray) -> np.ndarray:
        """Map fdo-pin coordinates (n,) to Pinocchio's configuration (nq,): θ -> (cos θ, sin θ)."""
        q = np.asarray(q, dtype=float)
        out = np.empty(self.model.nq)
        for i, joint in enumerate(self.model.joints[1:]):
            if joint.nq == 2:
                out[joint.idx_q] = math.cos(q[i])
                out[joint.idx_q + 1] = math.sin(q[i])
            else:
                out[joint.idx_q] = q[i]
        return out

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` position limits (rad or m), ±π where a joint is unbounded."""
        return (np.where(np.isfinite(self.position_lower), self.position_lower, -math.pi),
                np.where(np.isfinite(self.position_upper), self.position_upper, math.pi))

    def sample_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform random q inside :meth:`position_range`."""
        return rng.uniform(*self.position_range())

    def mass_matrix(self, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """M(q) (kg·m²), symmetric: Pinocchio's CRBA fills the upper triangle only."""
        upper = pin.crba(self.model, data or self.model.createData(), self.pinocchio_q(q))
        return np.triu(upper) + np.triu(upper, 1).T


def resolve_target(target: str | os.PathLike) -> tuple[str, Path, dict[str, float], tuple[str, str] | None]:
    """``(name, urdf_path, default_locks, chain)`` for a catalog name or a URDF path."""
    text = os.fspath(target)
    if text in CATALOG:
        entry = CATALOG[text]
        return entry.name, entry.urdf_path, dict(entry.default_locks), entry.chain
    looks_like_path = os.sep in text or "/" in text or text.lower().endswith((".urdf", ".xml"))
    if not looks_like_path and not Path(text).exists():
        raise FdoPinError(text, f"unknown robot name; known names: {', '.join(CATALOG)} (or give a URDF path)")
    path = Path(text)
    return path.stem, path, {}, None


def load_robot(
    target: str | os.PathLike,
    lock: Mapping[str, float] | None = None,
    chain: tuple[str, str] | None = None,
) -> Robot:
    """Load and validate ``target`` (URDF path or catalog name), locking ``lock`` (name -> rad or m).

    ``chain = (base_link, tip_link)`` keeps only the joints on the path from ``base_link`` down to
    ``tip_link`` (a catalog entry may name its own chain; ``chain`` replaces it) and locks the others
    (see :func:`chain_locks`).
    """
    name, urdf_path, catalog_locks, catalog_chain = resolve_target(target)
    chain = chain or catalog_chain
    root = _parse_urdf_xml(urdf_path)
    mimics = _check_urdf_xml(urdf_path, root)
    sidecar_path = sidecar_path_for(urdf_path)
    sidecar = load_sidecar(sidecar_path)

    full_model = _build_pinocchio_model(urdf_path)
    joint_names = list(full_model.names)[1:]
    locks = chain_locks(urdf_path, root, full_model, chain) if chain else {}
    locks.update(catalog_locks)
    locks.update(sidecar.lock)
    locks.update(lock or {})
    for joint_name in locks:
        if joint_name not in joint_names:
            source = sidecar_path if joint_name in sidecar.lock else urdf_path
            raise FdoPinError(
                source, f"cannot lock joint {joint_name!r}: no such movable joint (movable: {', '.join(joint_names)})"
            )
    for follower, leader in mimics.items():
        if follower not in locks:
            raise FdoPinError(
                urdf_path,
                f"joint {follower!r} mimics {leader!r}; mimic joints are not supported unless locked "
                f"(lock {follower!r}{' and ' + repr(leader) if leader not in locks else ''})",
            )
    model = _lock_joints(full_model, locks)
    return _finish_robot(name, urdf_path, sidecar, model, locks, joint_names, chain)


def chain_locks(urdf_path: Path, root: ElementTree.Element, model: pin.Model, chain: tuple[str, str]) -> dict[str, float]:
    """The locks that pick the arm ``chain = (base_link, tip_link)`` out of a bigger robot.

    Every movable joint of ``model`` (the URDF's full model) that is not on the path from
    ``base_link`` down to ``tip_link`` is locked at 0 rad (m) clipped into its position limits, so
    the links below the tip (a gripper) ride on it as a payload and every other branch is rigid.
    Refuses, naming ``urdf_path``, an unknown link or a tip that is not below the base.
    """
    base, tip = chain
    parent_joint = {joint.find("child").get("link"): joint for joint in root.findall("joint")
                    if joint.find("child") is not None and joint.find("parent") is not None}
    links = {link.get("name") for link in root.findall("link")}
    for link in (base, tip):
        if link not in links:
            raise FdoPinError(urdf_path, f"--chain {base}:{tip}: no link {link!r} in this URDF")
    on_path, link = set(), tip
    while link != base:
        joint = parent_joint.get(link)
        if joint is None:
            raise FdoPinError(urdf_path, f"--chain {base}:{tip}: link {tip!r} is not below link {base!r}")
        on_path.add(joint.get("name"))
        link = joint.find("parent").get("link")
    locks = {}
    for joint_id in range(1, model.njoints):
        joint_name = model.names[joint_id]
        if joint_name not in on_path:
            index = model.joints[joint_id].idx_q
            low, high = model.lowerPositionLimit[index], model.upperPositionLimit[index]
            locks[joint_name] = float(np.clip(0.0, low, high)) if model.joints[joint_id].nq == 1 else 0.0
    return locks


def _parse_urdf_xml(path: Path) -> ElementTree.Element:
    if not path.exists():
        raise FdoPinError(path, "no such file")
    if path.is_dir():
        raise FdoPinError(path, "is a directory, not a URDF file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise FdoPinError(path, f"cannot read ({error.__class__.__name__}: {error})") from None
    if not text.strip():
        raise FdoPinError(path, "empty file")
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise FdoPinError(path, f"malformed XML ({error})") from None
    if root.tag != "robot":
        raise FdoPinError(path, f"not a URDF: root element is <{root.tag}>, expected <robot>")
    if not root.findall("link"):
        raise FdoPinError(path, "URDF has no <link> elements")
    return root


def _floats(path: Path, where: str, text: str | None, count: int) -> np.ndarray:
    try:
        values = np.array([float(v) for v in (text or "").split()], dtype=float)
    except ValueError:
        raise FdoPinError(path, f"{where}: {text!r} is not {count} numbers") from None
    if values.size != count:
        raise FdoPinError(path, f"{where}: {text!r} is not {count} numbers")
    if not np.all(np.isfinite(values)):
        raise FdoPinError(path, f"{where}: {text!r} is not finite")
    return values


def _check_urdf_xml(path: Path, root: ElementTree.Element) -> dict[str, str]:
    """Refuse what Pinocchio would accept silently; return the mimic joints (follower -> leader)."""
    mimics: dict[str, str] = {}
    for joint in root.findall("joint"):
        joint_name = joint.get("name", "?")
        kind = joint.get("type", "")
        if kind in ("floating", "planar"):
            raise FdoPinError(
                path,
                f"joint {joint_name!r} is {kind}: fdo-pin controls fixed-base arms with revolute, "
                "continuous, prismatic and fixed joints only",
            )
        if kind not in SUPPORTED_URDF_JOINTS:
            raise FdoPinError(path, f"joint {joint_name!r} has unsupported type {kind!r}")
        axis_element = joint.find("axis")
        if kind != "fixed" and axis_element is not None:
            axis = _floats(path, f"joint {joint_name!r} <axis>", axis_element.get("xyz"), 3)
            if np.linalg.norm(axis) < 1e-12:
                raise FdoPinError(path, f"joint {joint_name!r} has a zero axis")
        mimic = joint.find("mimic")
        if mimic is not None and kind != "fixed":
            mimics[joint_name] = mimic.get("joint", "?")
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        link_name = link.get("name", "?")
        mass_element = inertial.find("mass")
        mass = _floats(path, f"link {link_name!r} <mass>", None if mass_element is None else mass_element.get("value"), 1)[0]
        if mass < 0:
            raise FdoPinError(path, f"link {link_name!r} has negative mass {mass:g} kg")
        inertia_element = inertial.find("inertia")
        if inertia_element is None:
            continue
        ixx, ixy, ixz, iyy, iyz, izz = (
            _floats(path, f"link {link_name!r} <inertia> {key}", inertia_element.get(key, "0"), 1)[0]
            for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        )
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        eigenvalues = np.linalg.eigvalsh(inertia)
        # Zero eigenvalues are physical (a point mass, a thin rod: finger_edu has one); negative are not.
        if eigenvalues[0] < -1e-12 * max(1.0, abs(eigenvalues[-1])):
            raise FdoPinError(
                path,
                f"link {link_name!r} has a rotational inertia that is not positive semi-definite "
                f"(eigenvalues {np.round(eigenvalues, 9).tolist()} kg·m²)",
            )
        point_mass = not inertia.any()
        if mass == 0 and not point_mass:
            raise FdoPinError(path, f"link {link_name!r} has zero mass but a non-zero inertia")
    return mimics


@contextlib.contextmanager
def _stderr_captured() -> Iterator[list[str]]:
    """Redirect file descriptor 2 (where urdfdom prints) into a buffer for the duration."""
    captured: list[str] = []
    with tempfile.TemporaryFile(mode="w+b") as buffer:
        saved = os.dup(2)
        os.dup2(buffer.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            buffer.seek(0)
            captured.append(buffer.read().decode("utf-8", "replace"))


def _build_pinocchio_model(path: Path) -> pin.Model:
    with _stderr_captured() as noise:
        try:
            model = pin.buildModelFromUrdf(str(path))
            error = None
        except (RuntimeError, ValueError) as caught:
            model, error = None, caught
    if model is None:
        # urdfdom's own first line says what is wrong; Pinocchio's exception only that something is.
        lines = [line.strip() for line in ("".join(noise) + "\n" + str(error)).splitlines() if line.strip()]
        detail = lines[0].removeprefix("Error:").strip() if lines else "no detail"
        raise FdoPinError(path, f"not a valid URDF model ({detail})")
    return model


def _lock_joints(model: pin.Model, locks: Mapping[str, float]) -> pin.Model:
    if not locks:
        return model
    reference = pin.neutral(model)
    ids = []
    for joint_name, value in locks.items():
        joint_id = model.getJointId(joint_name)
        joint = model.joints[joint_id]
        if joint.nq == 2:
            reference[joint.idx_q : joint.idx_q + 2] = (math.cos(value), math.sin(value))
        else:
            reference[joint.idx_q] = value
        ids.append(joint_id)
    return pin.buildReducedModel(model, sorted(ids), reference)


def _limits_or_inf(values: np.ndarray) -> np.ndarray:
    """URDF writes 0 for 'not given' velocity/effort limits; fdo-pin uses inf."""
    values = np.asarray(values, dtype=float).copy()
    values[~(values > 0)] = np.inf
    return values


def _finish_robot(
    name: str, urdf_path: Path, sidecar: Sidecar, model: pin.Model, locks: dict, all_joints: list[str],
    chain: tuple[str, str] | None,
) -> Robot:
    if model.nv == 0:
        raise FdoPinError(urdf_path, "model has no movable joint" + (" after locking" if locks else ""))
    kinds, axes, lower, upper = [], [], [], []
    for joint_id in range(1, model.njoints):
        joint = model.joints[joint_id]
        kind = _JOINT_KINDS.get(joint.shortname())
        if kind is None:
            raise FdoPinError(
                urdf_path, f"joint {model.names[joint_id]!r} is a {joint.shortname()}; only 1-DOF joints are supported"
            )
        data = joint.createData()
        joint.calc(data, pin.neutral(model)[joint.idx_q : joint.idx_q + joint.nq])
        subspace = np.asarray(data.S).reshape(6)  # Pinocchio motion: [linear; angular]
        axes.append(subspace[:3] if kind == "prismatic" else subspace[3:])
        kinds.append(kind)
        low, high = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
        bounded = kind != "continuous" and np.isfinite(low) and np.isfinite(high) and low < high
        lower.append(low if bounded else -np.inf)
        upper.append(high if bounded else np.inf)

    joints = list(model.names)[1:]
    armature = sidecar.per_joint("armature", joints, all_joints, model.armature)
    effort = sidecar.per_joint("effort_limit", joints, all_joints, _limits_or_inf(model.effortLimit))
    velocity = sidecar.per_joint("velocity_limit", joints, all_joints, _limits_or_inf(model.velocityLimit))
    viscous = sidecar.per_joint("viscous_friction", joints, all_joints, model.damping)
    coulomb = sidecar.per_joint("coulomb_friction", joints, all_joints, model.friction)
    model.armature = armature
    if sidecar.gravity is not None:
        model.gravity = pin.Motion(np.array(sidecar.gravity), np.zeros(3))
    model.damping = viscous
    model.friction = coulomb

    robot = Robot(
        name=name,
        urdf_path=urdf_path,
        sidecar_path=sidecar.path,
        model=model,
        joint_names=tuple(model.names[1:]),
        joint_kinds=tuple(kinds),
        joint_axes=np.array(axes),
        position_lower=np.array(lower),
        position_upper=np.array(upper),
        velocity_limit=velocity,
        effort_limit=effort,
        armature=armature,
        viscous_friction=viscous,
        coulomb_friction=coulomb,
        locked=dict(locks),
        controller_defaults=sidecar.controller,
        chain=chain,
    )
    _check_mass_matrix(robot)
    return robot


def _check_mass_matrix(robot: Robot) -> None:
    """Refuse models whose M(q) is not positive definite (e.g. a joint that moves no mass)."""
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(0)
    for q in [np.zeros(robot.dof)] + [robot.sample_configuration(rng) for _ in range(4)]:
        mass_matrix = robot.mass_matrix(q, data)
        if not np.all(np.isfinite(mass_matrix)):
            raise FdoPinError(robot.urdf_path, "the mass matrix is not finite (check masses and inertias)")
        eigenvalues, vectors = np.linalg.eigh(mass_matrix)
        if eigenvalues[0] <= 1e-12 * max(1.0, eigenvalues[-1]):
            joint = robot.joint_names[int(np.argmax(np.abs(vectors[:, 0])))]
            raise FdoPinError(
                robot.urdf_path,
                f"the mass matrix is not positive definite (joint {joint!r} moves no mass or inertia; "
                "give its link a mass or the joint an armature)",
            )
