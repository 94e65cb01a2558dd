"""Load a URDF into a validated, fixed-base Pinocchio model with n one-DOF joints.

A *target* is a URDF path or a name from :data:`fdo_pin.model.catalog.CATALOG`. Loading:

1. checks the file and its XML (Pinocchio accepts several invalid models silently);
2. builds the Pinocchio model with urdfdom's stderr noise captured, never shown (a link of zero
   mass is built with zero rotational inertia: a body without mass has none);
3. locks joints by name: with a *chain* ``(base_link, tip_link)`` every movable joint off the path
   from the base link down to the tip link at 0 clipped into its limits, then the catalog's
   defaults, the sidecar ``[lock]`` and the caller's locks override; then the mimic joints, which
   fdo-pin does not give a coordinate of their own: a follower whose leader is locked is locked
   where the leader puts it, a gripper (a leader and its followers with no free joint below them)
   is locked with its leader at 0 clipped into its limits, a free mimic joint with a joint of the
   arm below it is refused;
4. checks the inertias of the links that move (a link fixed to the world, by the URDF or by the
   locks, is not checked);
5. applies the sidecar (armature, friction, limit overrides) and checks that M(q) is positive
   definite.

Coordinates: fdo-pin uses one coordinate per joint, ``q ∈ R^n`` (rad or m). A continuous joint is
an angle here; Pinocchio stores it as (cos θ, sin θ), and :meth:`Robot.pinocchio_q` maps between.

What a URDF may say and what it may not (each refusal one line naming the file; each note one line,
a :class:`~fdo_pin.errors.FdoPinWarning`) is listed in docs/accepted-and-refused.md. In short: a URDF larger than :data:`MAX_URDF_BYTES` or with more than :data:`MAX_LINKS`
links, swapped limits, a link heavier than :data:`MAX_LINK_MASS_KG` and a lock outside the joint's
limits are refused; a 0 velocity or effort limit and equal position limits mean "not given" (as
urdfdom reads a missing attribute) and a rotational inertia that breaks the triangle inequality, a
mass below :data:`TINY_MASS_KG`, a zero mass with a non-zero inertia under a fixed or locked joint
and a gripper's mimic joints are accepted, each with a note, because real URDFs have them.
"""

from __future__ import annotations

import contextlib
import functools
import math
import numbers
import os
import tempfile
import warnings
import xml.etree.ElementTree as ElementTree
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import FdoPinError, FdoPinWarning
from ..files import read_regular_file
from .catalog import CATALOG
from .hardware import Hardware
from .sidecar import JOINT_RANGES, JOINT_UNITS, Sidecar, load_sidecar, sidecar_path_for

SUPPORTED_URDF_JOINTS = {"revolute", "continuous", "prismatic", "fixed"}
# Pinocchio's URDF builder takes time quadratic in the number of links (docs/accepted-and-refused.md, measured: 5,000
# links 0.14 s, 10,000 1.2 s, 40,000 34 s); example-robot-data's largest URDF has 130 links, 211 kB.
MAX_LINKS = 5000
MAX_URDF_BYTES = 16 * 2**20
MAX_LINK_MASS_KG = 1e5  # 100 t: no arm link weighs more; a 1e30 kg link is a unit error
TINY_MASS_KG = 1e-9  # real URDFs use placeholder masses down to 1e-9 kg (so101), never below
# A rotational inertia's eigenvalue down to -1e-6 of its largest is the URDF's rounding (printed to 6-7 digits)
INERTIA_ROUNDING = 1e-6
COORDINATE_BOUND = 1e8  # rad or m: a lock beyond it is refused (the controller step's INPUT_BOUND)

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
    hardware: Hardware = Hardware()  # the sidecar's [hardware]: the drive it is deployed on (ideal if none)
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
        plain, circle, plain_at, cos_at = self._configuration_layout
        out = np.empty(self.model.nq)
        out[plain_at] = q[plain]
        out[cos_at] = np.cos(q[circle])
        out[cos_at + 1] = np.sin(q[circle])
        return out

    @functools.cached_property
    def _configuration_layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Where each coordinate goes in Pinocchio's configuration: the coordinates with one entry
        and their indexes there, and the unbounded revolute ones with the index of their cos θ."""
        joints = list(self.model.joints)[1:]  # each access to model.joints copies the joints
        plain = [i for i, joint in enumerate(joints) if joint.nq == 1]
        circle = [i for i, joint in enumerate(joints) if joint.nq == 2]
        return (np.array(plain, dtype=int), np.array(circle, dtype=int),
                np.array([joints[i].idx_q for i in plain], dtype=int), np.array([joints[i].idx_q for i in circle], dtype=int))

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` position limits (rad or m), ±π where a joint is unbounded."""
        return (np.where(np.isfinite(self.position_lower), self.position_lower, -math.pi),
                np.where(np.isfinite(self.position_upper), self.position_upper, math.pi))

    def sample_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform random q inside :meth:`position_range`."""
        return rng.uniform(*self.position_range())

    def mass_matrix(self, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """M(q) (kg·m²), symmetric: Pinocchio's CRBA fills the upper triangle only."""
        mass = np.array(pin.crba(self.model, data or self.model.createData(), self.pinocchio_q(q)))
        below = np.tril_indices(self.dof, -1)
        mass[below] = mass.T[below]
        return mass


def require_robot(robot: object) -> Robot:
    """``robot`` if it is a :class:`Robot`; else :class:`FdoPinError` saying how to get one."""
    if not isinstance(robot, Robot):
        raise FdoPinError(f"robot {robot!r:.60}", f"is a {type(robot).__name__}, not a Robot: load one with "
                                                   "fdo_pin.model.robot.load_robot(path or name)")
    return robot


def resolve_target(target: str | os.PathLike) -> tuple[str, Path, dict[str, float], tuple[str, str] | None]:
    """``(name, urdf_path, default_locks, chain)`` for a catalog name or a URDF path.

    Anything else (``None``, a number, bytes, URDF text instead of a path, an empty name) is refused
    with :class:`FdoPinError`.
    """
    if not isinstance(target, (str, os.PathLike)):
        raise FdoPinError(f"target {target!r:.60}", "not a URDF path or robot name "
                                                     f"(expected str or os.PathLike, got {type(target).__name__})")
    text = os.fspath(target)
    if not isinstance(text, str):
        raise FdoPinError(f"target {target!r:.60}", "a path given as bytes; give it as str")
    if not text.strip():
        raise FdoPinError("target ''", "empty: give a URDF path or a robot name")
    if text.lstrip().startswith("<"):
        raise FdoPinError(f"target {text.strip()[:40]!r}...", "is URDF text, not a path: write it to a .urdf file and "
                                                               "give its path (logs attach the file; its sidecar sits beside it)")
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
    lock = _checked_locks(lock)
    chain = _checked_chain(chain) or catalog_chain
    root = _parse_urdf_xml(urdf_path)
    tree, notes = _check_urdf_xml(urdf_path, root)
    sidecar_path = sidecar_path_for(urdf_path)
    sidecar = load_sidecar(sidecar_path)

    massless = _zero_massless_inertias(root, tree)
    full_model = _build_pinocchio_model(urdf_path, ElementTree.tostring(root, encoding="unicode") if massless else None)
    joint_names = list(full_model.names)[1:]
    locks = chain_locks(urdf_path, root, full_model, chain, tree.mimics) if chain else {}
    locks.update(catalog_locks)
    locks.update(sidecar.lock)
    locks.update(lock)
    for joint_name, value in locks.items():
        source = sidecar_path if joint_name in sidecar.lock and joint_name not in lock else urdf_path
        _check_lock(full_model, joint_names, joint_name, value, source)
    notes += _settle_mimics(urdf_path, tree, full_model, locks)
    notes += _check_inertias(urdf_path, tree, locks, massless)
    model = _lock_joints(full_model, locks)
    robot = _finish_robot(name, urdf_path, sidecar, model, locks, joint_names, chain)
    _note(urdf_path, notes)
    return robot


def _checked_locks(lock: Mapping[str, float] | None) -> dict[str, float]:
    """``lock`` as ``{joint name: float}``: a mapping of names to finite real numbers, or refused."""
    if lock is None:
        return {}
    if not isinstance(lock, Mapping):
        raise FdoPinError(f"lock {lock!r:.60}", f"must be a mapping joint name -> value, got {type(lock).__name__}")
    checked = {}
    for joint_name, value in lock.items():
        if not isinstance(joint_name, str):
            raise FdoPinError(f"lock {joint_name!r}", "a joint name must be a str")
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise FdoPinError(f"lock {joint_name!r}", f"the value must be a finite number (rad or m), got {value!r}")
        checked[joint_name] = float(value)
    return checked


def _checked_chain(chain: tuple[str, str] | None) -> tuple[str, str] | None:
    """``chain`` as ``(base_link, tip_link)``, or refused."""
    if chain is None:
        return None
    pair = tuple(chain) if isinstance(chain, (tuple, list)) else ()
    if len(pair) != 2 or not all(isinstance(link, str) for link in pair):
        raise FdoPinError(f"chain {chain!r:.60}", "must be a pair (base_link, tip_link) of link names")
    return pair


def _check_lock(model: pin.Model, joint_names: list[str], joint_name: str, value: float, source: Path) -> None:
    """Refuse locking an unknown joint, or a joint outside its position limits (or beyond ±1e8)."""
    if joint_name not in joint_names:
        raise FdoPinError(
            source, f"cannot lock joint {joint_name!r}: no such movable joint (movable: {', '.join(joint_names)})"
        )
    joint = model.joints[model.getJointId(joint_name)]
    low, high = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
    bounded = joint.nq == 1 and math.isfinite(low) and math.isfinite(high) and low < high
    if bounded and not low <= value <= high:
        raise FdoPinError(source, f"cannot lock joint {joint_name!r} at {value:g}: outside its limits [{low:g}, {high:g}]")
    if abs(value) > COORDINATE_BOUND:
        raise FdoPinError(source, f"cannot lock joint {joint_name!r} at {value:g}: beyond ±{COORDINATE_BOUND:g}")


def chain_locks(urdf_path: Path, root: ElementTree.Element, model: pin.Model, chain: tuple[str, str],
                mimics: Mapping[str, Mimic] | None = None) -> dict[str, float]:
    """The locks that pick the arm ``chain = (base_link, tip_link)`` out of a bigger robot.

    Every movable joint of ``model`` (the URDF's full model) that is not on the path from
    ``base_link`` down to ``tip_link`` is locked at 0 rad (m) clipped into its position limits, so
    the links below the tip (a gripper) ride on it as a payload and every other branch is rigid; a
    mimic joint (a key of ``mimics``) is left out: it is locked where its leader is (see
    :func:`load_robot`). Refuses, naming ``urdf_path``, an unknown link or a tip that is not below the base.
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
    return {joint_name: _clipped(model, joint_name, 0.0) for joint_name in list(model.names)[1:]
            if joint_name not in on_path and joint_name not in (mimics or {})}


def _clipped(model: pin.Model, joint_name: str, value: float) -> float:
    """``value`` (rad or m) clipped into the position limits of joint ``joint_name``, where it has
    limits (a continuous joint has none; lower = upper means none given, see :func:`_check_limits`)."""
    joint = model.joints[model.getJointId(joint_name)]
    low, high = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
    if joint.nq != 1 or not low < high:
        return float(value)
    return float(np.clip(value, low, high))


def _parse_urdf_xml(path: Path) -> ElementTree.Element:
    data = read_regular_file(path, MAX_URDF_BYTES, "a URDF")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise FdoPinError(path, f"not UTF-8 text ({error})") from None
    if not text.strip():
        raise FdoPinError(path, "empty file")
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise FdoPinError(path, f"malformed XML ({error})") from None
    if root.tag != "robot":
        raise FdoPinError(path, f"not a URDF: root element is <{root.tag}>, expected <robot>")
    links = len(root.findall("link"))
    if not links:
        raise FdoPinError(path, "URDF has no <link> elements")
    if links > MAX_LINKS:
        raise FdoPinError(path, f"{links} links, more than the {MAX_LINKS} fdo-pin builds (Pinocchio's URDF builder "
                                "takes time quadratic in the links: 40,000 take about 20 s)")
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


@dataclass(frozen=True)
class Mimic:
    """A URDF ``<mimic>``: the follower stands at ``multiplier · q_leader + offset`` (rad or m)."""

    leader: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class UrdfTree:
    """What a URDF's XML says about its tree and bodies, read and checked once."""

    parent_joint: dict[str, str]  # link -> the joint it hangs from (none for the root)
    parent_link: dict[str, str]  # joint -> its parent link
    movable: frozenset[str]  # the joints that are not fixed
    mimics: dict[str, Mimic]  # follower joint -> its <mimic>
    inertials: dict[str, tuple[float, np.ndarray]]  # link -> (mass kg, rotational inertia at the COM (3, 3) kg·m²)

    def joints_above(self, link: str) -> Iterator[str]:
        """The movable joints on the path from ``link`` up to the root, nearest first.

        Only on a tree Pinocchio has built (urdfdom refuses cycles and links with two parents)."""
        joint = self.parent_joint.get(link)
        while joint is not None:
            if joint in self.movable:
                yield joint
            joint = self.parent_joint.get(self.parent_link[joint])


def _check_urdf_xml(path: Path, root: ElementTree.Element) -> tuple[UrdfTree, list[str]]:
    """Refuse what Pinocchio would accept silently; return the tree and the notes on its limits.

    Masses must be finite, non-negative and at most :data:`MAX_LINK_MASS_KG` on every link; the
    inertia checks that depend on which links move are :func:`_check_inertias`."""
    mimics: dict[str, Mimic] = {}
    parent_joint, parent_link, movable = {}, {}, set()
    unset: dict[str, list[str]] = {"position": [], "velocity": [], "effort": []}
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
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            parent_joint[child.get("link")] = joint_name
            parent_link[joint_name] = parent.get("link")
        if kind != "fixed":
            movable.add(joint_name)
        axis_element = joint.find("axis")
        if kind != "fixed" and axis_element is not None:
            axis = _floats(path, f"joint {joint_name!r} <axis>", axis_element.get("xyz"), 3)
            if np.linalg.norm(axis) < 1e-12:
                raise FdoPinError(path, f"joint {joint_name!r} has a zero axis")
        mimic = joint.find("mimic")
        if mimic is not None and kind != "fixed":
            mimics[joint_name] = Mimic(mimic.get("joint", "?"), *(
                _floats(path, f"joint {joint_name!r} <mimic> {key}", mimic.get(key, default), 1)[0]
                for key, default in (("multiplier", "1"), ("offset", "0"))))
        limit = joint.find("limit")
        if kind != "fixed" and limit is not None:
            _check_limits(path, joint_name, kind, limit, unset)
    for follower, mimic in mimics.items():
        if mimic.leader not in movable or mimic.leader == follower:
            raise FdoPinError(path, f"joint {follower!r} mimics {mimic.leader!r}, which is not another movable "
                                    "joint of this URDF")
        joint, seen = mimic.leader, {follower}
        while joint in mimics:
            if joint in seen:
                raise FdoPinError(path, f"joint {follower!r} mimics {mimic.leader!r}: the mimic joints form a cycle")
            seen.add(joint)
            joint = mimics[joint].leader
    inertials = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        link_name = link.get("name", "?")
        mass_element = inertial.find("mass")
        mass = _floats(path, f"link {link_name!r} <mass>", None if mass_element is None else mass_element.get("value"), 1)[0]
        if mass < 0:
            raise FdoPinError(path, f"link {link_name!r} has negative mass {mass:g} kg")
        if mass > MAX_LINK_MASS_KG:
            raise FdoPinError(path, f"link {link_name!r} has mass {mass:g} kg, more than {MAX_LINK_MASS_KG:g} kg "
                                    "(no arm link weighs that: check the units)")
        inertia_element = inertial.find("inertia")
        ixx, ixy, ixz, iyy, iyz, izz = (
            _floats(path, f"link {link_name!r} <inertia> {key}", inertia_element.get(key, "0"), 1)[0]
            if inertia_element is not None else 0.0
            for key in _INERTIA_KEYS
        )
        inertials[link_name] = (mass, np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
    forms = {"position": "lower = upper", "velocity": 'velocity="0"', "effort": 'effort="0"'}
    parts = [f"{forms[key]} on {', '.join(joints)}" for key, joints in unset.items() if joints]
    notes = [f"{'; '.join(parts)}: read as no limit (a missing attribute reads as 0 in urdfdom too)"] if parts else []
    return UrdfTree(parent_joint, parent_link, frozenset(movable), mimics, inertials), notes


_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def _zero_massless_inertias(root: ElementTree.Element, tree: UrdfTree) -> list[str]:
    """Write a zero rotational inertia into ``root`` for every link of zero mass that has one; return their names.

    A body without mass has no rotational inertia (every moment is ``∫ r² dm``); a zero mass with a
    non-zero inertia is pybullet's convention for a link fixed to the world or a massless frame on
    another link. Whether the link may be read so is decided with the locks (:func:`_check_inertias`)."""
    names = [name for name, (mass, inertia) in tree.inertials.items() if mass == 0 and inertia.any()]
    for link in root.findall("link"):
        if link.get("name") in names:
            element = link.find("inertial/inertia")
            for key in _INERTIA_KEYS:
                element.set(key, "0")
    return names


def _settle_mimics(path: Path, tree: UrdfTree, model: pin.Model, locks: dict[str, float]) -> list[str]:
    """Lock the mimic joints into ``locks`` (name -> rad or m) as one coordinate per joint allows; return the note.

    fdo-pin gives every joint its own coordinate, so a mimic joint is never free with its leader:

    - a follower whose leader is locked is locked where the leader puts it, ``multiplier · q_leader
      + offset`` (clipped into its limits); a follower locked by the caller stays there and its leader
      stays free;
    - a leader and its free followers with no other free joint below them (a gripper) are locked, the
      leader at 0 clipped into its limits (as the catalog locks Panda's fingers);
    - a free mimic joint with a free joint of the arm below it is refused.
    """
    settled: dict[str, str] = {}  # joint -> how it was placed, for the note

    def follow_locked_leaders() -> None:
        changed = True
        while changed:
            changed = False
            for follower, mimic in tree.mimics.items():
                if follower not in locks and mimic.leader in locks:
                    locks[follower] = _clipped(model, follower, mimic.multiplier * locks[mimic.leader] + mimic.offset)
                    settled[follower] = f"{follower!r} = {locks[follower]:g} (follows {mimic.leader!r})"
                    changed = True

    follow_locked_leaders()

    def first_leader(joint: str) -> str:  # the joint a chain of free mimic joints follows in the end
        while joint in tree.mimics and joint not in locks:
            joint = tree.mimics[joint].leader
        return joint

    for leader in dict.fromkeys(first_leader(follower) for follower in tree.mimics if follower not in locks):
        group = {leader} | {joint for joint in tree.mimics if joint not in locks and first_leader(joint) == leader}
        below = next((joint for joint in sorted(tree.movable - group - locks.keys())
                      if group.intersection(tree.joints_above(tree.parent_link[joint]))), None)
        if below is not None:
            follower = next(joint for joint in tree.mimics if joint in group)
            raise FdoPinError(path, f"joint {follower!r} mimics {tree.mimics[follower].leader!r} and joint {below!r} "
                                    "of the arm is below it: fdo-pin gives every joint its own coordinate and follows "
                                    f"mimic joints only on a gripper; lock {follower!r} (--lock)")
        locks[leader] = _clipped(model, leader, 0.0)
        settled[leader] = f"{leader!r} = {locks[leader]:g}"
        follow_locked_leaders()
    if not settled:
        return []
    return [f"mimic joint(s) locked (fdo-pin gives every joint its own coordinate): {', '.join(settled.values())}; "
            "--lock NAME=VALUE puts a leader elsewhere, its followers follow"]


def _check_inertias(path: Path, tree: UrdfTree, locks: Mapping[str, float], massless: list[str]) -> list[str]:
    """Check the inertias of the links that move once ``locks`` are applied; return the notes.

    A link moves when a free (movable, unlocked) joint is above it; a link fixed to the world moves
    no joint and is not checked. On a moving link a rotational inertia with an eigenvalue below
    −:data:`INERTIA_ROUNDING` × its largest is refused (smaller negative ones are the URDF's
    rounding), and so is a zero mass with a non-zero inertia when the link's own joint is free (it is
    a body the arm drives: its mass or its inertia is wrong, fdo-pin cannot tell which); a zero mass
    under a fixed or locked joint is a massless frame, read with zero inertia
    (:func:`_zero_massless_inertias`). A mass below :data:`TINY_MASS_KG` and a rotational inertia
    that breaks the triangle inequality are accepted with a note, because real URDFs have them.
    """
    # link -> the nearest free joint above it, None if fixed to the world
    riders = {link: next((joint for joint in tree.joints_above(link) if joint not in locks), None)
              for link in tree.inertials}
    tiny: dict[str, float] = {}
    triangle: dict[str, float] = {}
    for link_name, (mass, inertia) in tree.inertials.items():
        rider = riders[link_name]
        if link_name in massless:
            if rider is not None and rider == tree.parent_joint.get(link_name):
                raise FdoPinError(path, f"link {link_name!r} has zero mass but a non-zero inertia and joint {rider!r} "
                                        "moves it: a body without mass has no inertia; give its mass, or a zero "
                                        f"inertia if it is a massless frame (or lock {rider!r})")
            continue
        if rider is None:
            continue
        eigenvalues = np.linalg.eigvalsh(inertia)
        # Zero eigenvalues are physical (a point mass, a thin rod: finger_edu has one); negative are not.
        if eigenvalues[0] < -INERTIA_ROUNDING * eigenvalues[-1]:
            raise FdoPinError(
                path,
                f"link {link_name!r} has a rotational inertia that is not positive semi-definite "
                f"(eigenvalues {[float(f'{value:.3g}') for value in eigenvalues]} kg·m²) "
                f"and joint {rider!r} moves it",
            )
        if 0 < mass < TINY_MASS_KG:
            tiny[link_name] = mass
        excess = eigenvalues[2] - eigenvalues[0] - eigenvalues[1]
        if excess > 1e-9 * eigenvalues[2]:
            triangle[link_name] = excess / eigenvalues[2]
    notes = []
    if massless:
        where = [f"{name!r} ({'fixed to the world' if riders[name] is None else f'rides on {riders[name]!r}'})"
                 for name in massless]
        notes.append(f"link(s) {', '.join(where)} have zero mass but a non-zero inertia (pybullet's convention for a "
                     "link fixed to the world or a massless frame): read as massless, inertia 0")
    if tiny:
        notes.append(f"link(s) {', '.join(f'{name!r} ({mass:g} kg)' for name, mass in tiny.items())} lighter than "
                     f"{TINY_MASS_KG:g} kg: accepted as a placeholder mass; check the units (0 means massless)")
    if triangle:
        worst = max(triangle, key=triangle.get)
        notes.append(f"rotational inertia of link(s) {', '.join(map(repr, triangle))} breaks the triangle inequality "
                     f"(largest principal moment > sum of the others, by {100 * triangle[worst]:.0f} % of it on "
                     f"{worst!r}): physically impossible, accepted as real URDFs have it (PR2, Romeo)")
    return notes


def _check_limits(path: Path, joint_name: str, kind: str, limit: ElementTree.Element,
                  unset: dict[str, list[str]]) -> None:
    """Refuse swapped position limits; collect in ``unset`` the limits a URDF leaves out by writing 0
    (velocity, effort) or lower = upper (position), as urdfdom reads a missing attribute."""
    values = {key: _floats(path, f"joint {joint_name!r} <limit> {key}", limit.get(key), 1)[0]
              for key in ("lower", "upper", "velocity", "effort") if limit.get(key) is not None}
    if kind != "continuous" and "lower" in values and "upper" in values:
        if values["lower"] > values["upper"]:
            raise FdoPinError(path, f"joint {joint_name!r} has lower limit {values['lower']:g} above its upper "
                                    f"limit {values['upper']:g} (swapped?)")
        if values["lower"] == values["upper"]:
            unset["position"].append(joint_name)
    for key in ("velocity", "effort"):
        if values.get(key) == 0:
            unset[key].append(joint_name)
        elif key in values:  # a limit that leaves no task (the sidecar's floor); 0 reads as none, above
            low = JOINT_RANGES[f"{key}_limit"][0]
            if not values[key] >= low:
                raise FdoPinError(path, f"joint {joint_name!r} <limit> {key} = {values[key]:g} is below "
                                        f"{low:g} {JOINT_UNITS[f'{key}_limit']} (0 or none for no limit)")


def _note(path: Path, notes: list[str]) -> None:
    """One :class:`FdoPinWarning` per note, at ``load_robot``'s caller."""
    for text in notes:
        warnings.warn(f"{path}: {text}", FdoPinWarning, stacklevel=3)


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


def _build_pinocchio_model(path: Path, text: str | None = None) -> pin.Model:
    """Pinocchio's model of the URDF at ``path``, or of ``text`` (that URDF edited) if given."""
    with _stderr_captured() as noise:
        try:
            model = pin.buildModelFromUrdf(str(path)) if text is None else pin.buildModelFromXML(text)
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
        hardware=sidecar.hardware,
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
            weakest = int(np.argmax(np.abs(vectors[:, 0])))
            joint, diagonal = robot.joint_names[weakest], np.diag(mass_matrix)
            if diagonal[weakest] > 1e-12 * max(1.0, float(np.max(diagonal))):
                involved = [robot.joint_names[i] for i in np.flatnonzero(np.abs(vectors[:, 0]) > 0.1)]
                raise FdoPinError(
                    robot.urdf_path,
                    f"the mass matrix is singular or ill-conditioned (eigenvalues {eigenvalues[0]:.3g} to "
                    f"{eigenvalues[-1]:.3g} kg·m², beyond a 1e12 ratio): moving {', '.join(map(repr, involved))} "
                    "together moves next to no inertia; check for repeated joint axes, and the masses, inertias "
                    "and their units",
                )
            raise FdoPinError(
                robot.urdf_path,
                f"the mass matrix is not positive definite (joint {joint!r} moves no mass or inertia; "
                "give its link a mass or the joint an armature)",
            )
