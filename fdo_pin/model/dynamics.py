"""Symbolic rigid-body dynamics: Pinocchio's algorithms transcribed into CasADi SX.

PyPI's ``pin`` has no ``pinocchio.casadi``, so these recursions walk Pinocchio's own ``Model``
(parents, joint placements, joint axes, spatial inertias, armature) in Pinocchio's conventions
(:mod:`fdo_pin.model.spatial`) and build CasADi expressions of the same size as the recursions:
O(n) for RNEA and ABA, O(n·depth) for CRBA and the Coriolis matrix. Nothing is expanded
symbolically.

Equation of motion (docs/method.md §1, eq. 2, nominal part): ``M(q) q̈ + C(q, q̇) q̇ + g(q) = τ`` with
``M`` including the armature on its diagonal and ``Ṁ − 2C`` skew-symmetric.

:func:`dynamics_functions` returns named ``casadi.Function`` objects (each a :class:`CheckedFunction`:
a wrong number of arguments, a wrong size or a non-finite number is refused with
:class:`~fdo_pin.errors.FdoPinError` naming the input, never CasADi's ``RuntimeError``):

===========  ==================  ==========  =====================================
name         inputs              output      meaning
===========  ==================  ==========  =====================================
``M``        q                   M           joint-space inertia (kg·m²), CRBA
``C``        q, v                C           Coriolis matrix, Pinocchio's convention
``g``        q                   g           generalized gravity (N·m)
``nle``      q, v                nle         ``C q̇ + g`` (N·m)
``rnea``     q, v, a             tau         inverse dynamics (N·m)
``ddq``      q, v, tau           ddq         forward dynamics (rad/s²)
===========  ==================  ==========  =====================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import FdoPinError
from .robot import Robot, require_robot
from .spatial import (
    SX,
    Force,
    Inertia,
    Motion,
    Placement,
    axis_rotation,
    force_cross_matrix,
    force_from_vector,
    momentum_cross_matrix,
    motion_cross_matrix,
    motion_from_vector,
)


@dataclass(frozen=True)
class Joint:
    """One 1-DOF joint of the tree, with the body it moves (everything in the joint's frame)."""

    parent: int  # index into the joint list, -1 for the fixed base
    kind: str  # "revolute" | "continuous" | "prismatic"
    axis: np.ndarray  # unit axis (3,)
    placement_rotation: np.ndarray  # (3, 3): joint frame in the parent joint frame at q = 0
    placement_translation: np.ndarray  # (3,)
    mass: float  # kg
    com: np.ndarray  # (3,) m
    inertia_at_com: np.ndarray  # (3, 3) kg·m²
    armature: float  # kg·m² (kg)


@dataclass(frozen=True)
class TreeModel:
    """The kinematic tree read off a Pinocchio model; joints are ordered parents first."""

    joints: tuple[Joint, ...]
    gravity: np.ndarray  # (3,) m/s², base frame
    # Symbolic overrides of the bodies' spatial inertias and the armature (a true model whose mismatch
    # is an input, see fdo_pin.sim.native); None: the numeric values of ``joints``.
    inertias: tuple[Inertia, ...] | None = None
    armature: SX | None = None

    def with_bodies(self, inertias: list[Inertia], armature: SX) -> "TreeModel":
        """The same tree with symbolic body inertias (frame of each joint) and armature (n,)."""
        return TreeModel(self.joints, self.gravity, tuple(inertias), armature)

    def joint_armature(self, i: int):
        """Armature of joint i (kg·m² or kg), numeric or symbolic."""
        return self.joints[i].armature if self.armature is None else self.armature[i]

    @property
    def dof(self) -> int:
        return len(self.joints)

    @staticmethod
    def from_robot(robot: Robot) -> "TreeModel":
        """Walk ``robot.model`` (Pinocchio) into a :class:`TreeModel`."""
        model = robot.model
        joints = []
        for i in range(robot.dof):
            placement, inertia = model.jointPlacements[i + 1], model.inertias[i + 1]
            joints.append(
                Joint(
                    parent=int(model.parents[i + 1]) - 1,
                    kind=robot.joint_kinds[i],
                    axis=_snapped(robot.joint_axes[i]),
                    placement_rotation=_snapped(placement.rotation),
                    placement_translation=_snapped(placement.translation),
                    mass=float(inertia.mass),
                    com=_snapped(inertia.lever),
                    inertia_at_com=np.array(inertia.inertia),
                    armature=float(model.armature[i]),
                )
            )
        return TreeModel(tuple(joints), np.array(model.gravity.linear))


SNAP_TOLERANCE = 1e-12


def _snapped(values: np.ndarray) -> np.ndarray:
    """Entries within 1e-12 of 0 or ±1 made exact: a URDF rpy of ±π/2 gives 2e-16 for 0, which would
    keep every product with it in the expression; exact zeros and ones let CasADi drop them."""
    values = np.array(values, dtype=float)
    for target in (0.0, 1.0, -1.0):
        values[np.abs(values - target) < SNAP_TOLERANCE] = target
    return values


def _subspace(joint: Joint) -> Motion:
    """Motion subspace S of the joint (unit joint velocity), in the joint frame."""
    axis, zero = SX(ca.DM(joint.axis)), SX.zeros(3, 1)
    return Motion(axis, zero) if joint.kind == "prismatic" else Motion(zero, axis)


def _project(joint: Joint, f: Force) -> SX:
    """``Sᵀ f``: the joint-space component of a spatial force."""
    return _subspace(joint).vector().T @ f.vector()


def joint_placements(tree: TreeModel, q: SX) -> list[Placement]:
    """``liMi`` of every joint at ``q``: placement at zero times the joint motion (rad or m)."""
    placements = []
    for i, joint in enumerate(tree.joints):
        rotation0 = ca.DM(joint.placement_rotation)
        translation0 = ca.DM(joint.placement_translation)
        if joint.kind == "prismatic":
            translation = translation0 + ca.mtimes(rotation0, ca.DM(joint.axis) * q[i])
            placements.append(Placement(SX(rotation0), SX(translation)))
        else:
            placements.append(Placement(ca.mtimes(rotation0, axis_rotation(joint.axis, q[i])), SX(translation0)))
    return placements


def _body_inertias(tree: TreeModel) -> list[Inertia]:
    if tree.inertias is not None:
        return list(tree.inertias)
    return [Inertia.from_com(j.mass, j.com, j.inertia_at_com) for j in tree.joints]


def _velocities(tree: TreeModel, placements: list[Placement], v: SX) -> list[Motion]:
    """Body spatial velocities ``v_i = liMiᵀ v_parent + S_i q̇_i`` (frame i)."""
    velocities: list[Motion] = []
    for i, joint in enumerate(tree.joints):
        joint_velocity = _subspace(joint).scaled(v[i])
        if joint.parent < 0:
            velocities.append(joint_velocity)
        else:
            velocities.append(placements[i].act_inv_motion(velocities[joint.parent]) + joint_velocity)
    return velocities


def rnea(tree: TreeModel, q: SX, v: SX, a: SX) -> SX:
    """Inverse dynamics ``τ = M(q) a + C(q, v) v + g(q)`` (N·m), recursive Newton–Euler.

    Forward: ``a_i = liMiᵀ a_parent + S_i a_i + v_i × (S_i q̇_i)`` from ``a_0 = −gravity``;
    ``f_i = Y_i a_i + v_i ×* Y_i v_i``. Backward: ``τ_i = S_iᵀ f_i + armature_i a_i``,
    ``f_parent += liMi f_i``.
    """
    placements = joint_placements(tree, q)
    velocities = _velocities(tree, placements, v)
    inertias = _body_inertias(tree)
    base_acceleration = Motion(SX(ca.DM(-tree.gravity)), SX.zeros(3, 1))
    accelerations: list[Motion] = []
    forces: list[Force] = []
    for i, joint in enumerate(tree.joints):
        parent_acceleration = base_acceleration if joint.parent < 0 else accelerations[joint.parent]
        subspace = _subspace(joint)
        acceleration = (
            placements[i].act_inv_motion(parent_acceleration)
            + subspace.scaled(a[i])
            + velocities[i].cross(subspace.scaled(v[i]))
        )
        accelerations.append(acceleration)
        forces.append(inertias[i].apply(acceleration) + velocities[i].cross_force(inertias[i].apply(velocities[i])))
    tau = [None] * tree.dof
    for i in reversed(range(tree.dof)):
        joint = tree.joints[i]
        tau[i] = _project(joint, forces[i]) + tree.joint_armature(i) * a[i]
        if joint.parent >= 0:
            forces[joint.parent] = forces[joint.parent] + placements[i].act_force(forces[i])
    return ca.vertcat(*tau)


def _ancestors(tree: TreeModel, i: int) -> list[int]:
    """Strict ancestors of joint i, nearest first."""
    chain, j = [], tree.joints[i].parent
    while j >= 0:
        chain.append(j)
        j = tree.joints[j].parent
    return chain


def _force_to_ancestors(tree: TreeModel, placements: list[Placement], i: int, f: Force) -> list[tuple[int, Force]]:
    """``f`` (frame i) expressed in the frame of each strict ancestor j, as ``(j, f_j)``."""
    out, child = [], i
    for j in _ancestors(tree, i):
        f = placements[child].act_force(f)
        out.append((j, f))
        child = j
    return out


def _composite_inertias(tree: TreeModel, placements: list[Placement]) -> list[Inertia]:
    """Subtree inertias ``Yc_i = Y_i + Σ_children liMi Yc_child`` (frame i)."""
    composite = _body_inertias(tree)
    for i in reversed(range(tree.dof)):
        parent = tree.joints[i].parent
        if parent >= 0:
            composite[parent] = composite[parent] + placements[i].act_inertia(composite[i])
    return composite


def crba(tree: TreeModel, q: SX) -> SX:
    """Joint-space inertia ``M(q)`` (kg·m²), composite rigid-body algorithm, armature included.

    ``M_ii = S_iᵀ Yc_i S_i + armature_i`` and ``M_ji = S_jᵀ (ʲX*_i Yc_i S_i)`` for ancestors j.
    """
    placements = joint_placements(tree, q)
    composite = _composite_inertias(tree, placements)
    mass_matrix = SX.zeros(tree.dof, tree.dof)
    for i, joint in enumerate(tree.joints):
        momentum = composite[i].apply(_subspace(joint))
        mass_matrix[i, i] = _project(joint, momentum) + tree.joint_armature(i)
        for j, momentum_j in _force_to_ancestors(tree, placements, i, momentum):
            mass_matrix[i, j] = mass_matrix[j, i] = _project(tree.joints[j], momentum_j)
    return mass_matrix


def coriolis_matrix(tree: TreeModel, q: SX, v: SX) -> SX:
    """Coriolis matrix ``C(q, v)`` (N·m·s/rad) with ``C v = nle − g`` and ``Ṁ − 2C`` skew.

    Body level: ``C = Σ_k J_kᵀ (Y_k J̇_k + B_k J_k)`` with
    ``B_k = ½ ([v_k×*] Y_k − Y_k [v_k×] + [(Y_k v_k)×̄])``, the factorization Pinocchio's
    ``computeCoriolisMatrix`` uses. Composite form (frame i): ``Bc_i = B_i + Σ ʲX* Bc X⁻¹``;
    ``C_ii = S_iᵀ(Yc_i Ṡ_i + Bc_i S_i)``, and for ancestors j of i
    ``C_ji = S_jᵀ X*(Yc_i Ṡ_i + Bc_i S_i)``, ``C_ij = Ṡ_jᵀ X*(Yc_i S_i) + S_jᵀ X*(Bc_iᵀ S_i)``
    with ``Ṡ_i = v_i × S_i``.
    """
    placements = joint_placements(tree, q)
    velocities = _velocities(tree, placements, v)
    inertias = _body_inertias(tree)
    composite = _composite_inertias(tree, placements)
    composite_b = []
    for inertia, velocity in zip(inertias, velocities):
        matrix = inertia.matrix()
        composite_b.append(
            0.5
            * (
                ca.mtimes(force_cross_matrix(velocity), matrix)
                - ca.mtimes(matrix, motion_cross_matrix(velocity))
                + momentum_cross_matrix(inertia.apply(velocity))
            )
        )
    for i in reversed(range(tree.dof)):
        parent = tree.joints[i].parent
        if parent >= 0:
            placement = placements[i]
            composite_b[parent] = composite_b[parent] + ca.mtimes(
                ca.mtimes(placement.force_matrix(), composite_b[i]), placement.inverse_motion_matrix()
            )

    coriolis = SX.zeros(tree.dof, tree.dof)
    for i, joint in enumerate(tree.joints):
        subspace = _subspace(joint)
        subspace_rate = velocities[i].cross(subspace)
        column = composite[i].apply(subspace_rate) + force_from_vector(ca.mtimes(composite_b[i], subspace.vector()))
        coriolis[i, i] = _project(joint, column)
        momentum = composite[i].apply(subspace)
        b_transposed = force_from_vector(ca.mtimes(composite_b[i].T, subspace.vector()))
        column_up = _force_to_ancestors(tree, placements, i, column)
        momentum_up = _force_to_ancestors(tree, placements, i, momentum)
        b_up = _force_to_ancestors(tree, placements, i, b_transposed)
        for (j, column_j), (_, momentum_j), (_, b_j) in zip(column_up, momentum_up, b_up):
            ancestor = tree.joints[j]
            coriolis[j, i] = _project(ancestor, column_j)
            coriolis[i, j] = momentum_j.dot(velocities[j].cross(_subspace(ancestor))) + _project(ancestor, b_j)
    return coriolis


def aba(tree: TreeModel, q: SX, v: SX, tau: SX) -> SX:
    """Forward dynamics ``q̈ = M⁻¹(τ − C v − g)`` (rad/s²), articulated-body algorithm.

    Backward: ``U = IA S``, ``D = Sᵀ U + armature``, ``u = τ − Sᵀ pA``,
    ``IA_parent += X*(IA − U D⁻¹ Uᵀ)X⁻¹``, ``pA_parent += X*(pA + Ia c + U D⁻¹ u)``.
    Forward: ``a = X⁻¹ a_parent + c``, ``q̈ = D⁻¹(u − Uᵀ a)``, ``a += S q̈``.
    """
    placements = joint_placements(tree, q)
    velocities = _velocities(tree, placements, v)
    inertias = _body_inertias(tree)
    bias = [velocities[i].cross(_subspace(j).scaled(v[i])).vector() for i, j in enumerate(tree.joints)]
    articulated = [inertia.matrix() for inertia in inertias]
    bias_force = [velocities[i].cross_force(inertias[i].apply(velocities[i])).vector() for i in range(tree.dof)]
    handles, divisors, innovations = [None] * tree.dof, [None] * tree.dof, [None] * tree.dof
    for i in reversed(range(tree.dof)):
        joint = tree.joints[i]
        s = _subspace(joint).vector()
        handles[i] = ca.mtimes(articulated[i], s)
        divisors[i] = ca.mtimes(s.T, handles[i]) + tree.joint_armature(i)
        innovations[i] = tau[i] - ca.mtimes(s.T, bias_force[i])
        if joint.parent >= 0:
            reduced = articulated[i] - ca.mtimes(handles[i], handles[i].T) / divisors[i]
            force = bias_force[i] + ca.mtimes(reduced, bias[i]) + handles[i] * (innovations[i] / divisors[i])
            placement = placements[i]
            articulated[joint.parent] = articulated[joint.parent] + ca.mtimes(
                ca.mtimes(placement.force_matrix(), reduced), placement.inverse_motion_matrix()
            )
            bias_force[joint.parent] = bias_force[joint.parent] + ca.mtimes(placement.force_matrix(), force)
    base_acceleration = Motion(SX(ca.DM(-tree.gravity)), SX.zeros(3, 1))
    accelerations: list[Motion] = []
    ddq = [None] * tree.dof
    for i, joint in enumerate(tree.joints):
        parent_acceleration = base_acceleration if joint.parent < 0 else accelerations[joint.parent]
        acceleration = placements[i].act_inv_motion(parent_acceleration).vector() + bias[i]
        ddq[i] = (innovations[i] - ca.mtimes(handles[i].T, acceleration)) / divisors[i]
        accelerations.append(motion_from_vector(acceleration + _subspace(joint).vector() * ddq[i]))
    return ca.vertcat(*ddq)


def factor_pattern(tree: TreeModel) -> list[tuple[int, int]]:
    """The entries ``(k, i)`` of :func:`tree_factor` that :func:`tree_apply` reads: ``i = k`` (D) and every
    ancestor i of joint k (L), row by row."""
    entries = []
    for k, joint in enumerate(tree.joints):
        entries.append((k, k))
        i = joint.parent
        while i >= 0:
            entries.append((k, i))
            i = tree.joints[i].parent
    return entries


def tree_factor(tree: TreeModel, mass_matrix: SX) -> SX:
    """The sparse ``Lᵀ D L`` factorization of a tree's M (Featherstone, RBDA §6.3): D on the diagonal,
    L below it on the ancestor pattern (:func:`factor_pattern`; fill-in stays there, so a serial chain
    costs O(n³/6) and a branched tree less); the other entries are M's, never read."""
    parent = [joint.parent for joint in tree.joints]
    factor = SX(mass_matrix)
    for k in reversed(range(tree.dof)):
        i = parent[k]
        while i >= 0:
            ratio = factor[k, i] / factor[k, k]
            j = i
            while j >= 0:
                factor[i, j] = factor[i, j] - ratio * factor[k, j]
                j = parent[j]
            factor[k, i] = ratio
            i = parent[i]
    return factor


def tree_apply(tree: TreeModel, factor: SX, rhs: SX) -> SX:
    """``x = M⁻¹ rhs`` from :func:`tree_factor`'s factors: ``L⁻ᵀ``, ``D⁻¹``, ``L⁻¹`` (one factorization
    serves any number of right-hand sides)."""
    parent = [joint.parent for joint in tree.joints]
    x = [rhs[i] for i in range(tree.dof)]
    for i in reversed(range(tree.dof)):  # x <- L⁻ᵀ x
        j = parent[i]
        while j >= 0:
            x[j] = x[j] - factor[i, j] * x[i]
            j = parent[j]
    x = [x[i] / factor[i, i] for i in range(tree.dof)]  # x <- D⁻¹ x
    for i in range(tree.dof):  # x <- L⁻¹ x
        j = parent[i]
        while j >= 0:
            x[i] = x[i] - factor[i, j] * x[j]
            j = parent[j]
    return ca.vertcat(*x)


def tree_solve(tree: TreeModel, mass_matrix: SX, rhs: SX) -> SX:
    """Solve ``M x = rhs`` by the sparse ``Lᵀ D L`` factorization of a tree's M (:func:`tree_factor`,
    :func:`tree_apply`)."""
    return tree_apply(tree, tree_factor(tree, mass_matrix), rhs)


def forward_dynamics_by_solve(tree: TreeModel, q: SX, v: SX, tau: SX) -> SX:
    """``q̈ = M⁻¹(τ − nle)`` with M from :func:`crba` and :func:`tree_solve` (rad/s²)."""
    return tree_solve(tree, crba(tree, q), tau - rnea(tree, q, v, SX.zeros(tree.dof, 1)))


FORWARD_DYNAMICS_METHODS = {"aba": aba, "solve": forward_dynamics_by_solve}


@dataclass(frozen=True)
class Dynamics:
    """Named CasADi Functions of the nominal dynamics (see the module docstring)."""

    M: ca.Function
    C: ca.Function
    g: ca.Function
    nle: ca.Function
    rnea: ca.Function
    ddq: ca.Function
    forward_dynamics_method: str

    def functions(self) -> dict[str, ca.Function]:
        return {name: getattr(self, name) for name in ("M", "C", "g", "nle", "rnea", "ddq")}

    def instruction_counts(self) -> dict[str, int]:
        return {name: function.n_instructions() for name, function in self.functions().items()}


class CheckedFunction(ca.Function):
    """A CasADi Function whose call checks its arguments first, refusing bad ones with
    :class:`~fdo_pin.errors.FdoPinError` (``M(q): needs 2 value(s), got 3``) instead of CasADi's
    ``RuntimeError`` or ``NotImplementedError``.

    Positional or keyword arguments, one per input. A numeric one (number, list, numpy array, DM)
    must hold the input's number of values, as a flat vector or in the input's shape (or its
    transpose), and with ``finite`` be finite; a symbolic one (SX, MX) must have that many entries.
    It is still a ``casadi.Function`` (code generation, ``n_instructions``, calls inside other
    expressions are unchanged).
    """

    def __init__(self, function: ca.Function, finite: bool = True) -> None:
        super().__init__(function)
        self.finite = finite
        self._names = tuple(function.name_in())  # asked once: each CasADi query costs a Python round trip
        self._label = f"{function.name()}({', '.join(self._names)})"
        self._inputs = [(f"{function.name()}({name})", function.numel_in(i), (function.size1_in(i), function.size2_in(i)))
                        for i, name in enumerate(self._names)]

    def __call__(self, *args, **kwargs):
        """Check the arguments (see the class docstring), then call the Function."""
        if kwargs:
            unknown = sorted(set(kwargs) - set(self._names))
            if args or unknown:
                raise FdoPinError(self._label, f"called with {len(args)} positional argument(s) and keyword(s) "
                                               f"{sorted(kwargs)}")
            for name, value in kwargs.items():
                self._check(self._names.index(name), value)
        elif len(args) != len(self._names):
            raise FdoPinError(self._label, f"needs {len(self._names)} argument(s), got {len(args)}")
        for index, value in enumerate(args):
            self._check(index, value)
        return super().__call__(*args, **kwargs)

    def _check(self, index: int, value: object) -> None:
        where, expected, shape = self._inputs[index]
        if isinstance(value, (ca.SX, ca.MX)):
            if value.numel() != expected:
                raise FdoPinError(where, f"needs {expected} entries, got a {value.size1()}x{value.size2()} expression")
            return
        try:
            array = np.asarray(value.full() if isinstance(value, ca.DM) else value, dtype=float)
        except (TypeError, ValueError):
            raise FdoPinError(where, f"must be {expected} number(s), got {type(value).__name__}") from None
        if array.size != expected or (array.ndim > 1 and array.shape not in (shape, shape[::-1])):
            raise FdoPinError(where, f"needs {expected} value(s), got {array.size} (shape {array.shape})")
        if self.finite and not np.isfinite(array).all():
            raise FdoPinError(where, f"is not finite: {array.ravel().tolist()}")


_FUNCTION_NAME = re.compile(r"[A-Za-z](?:_?[A-Za-z0-9])*")  # what CasADi accepts as a Function name


def check_function_name(name: str, where: str) -> str:
    """``name`` if CasADi accepts it as a Function name (a letter, then letters, digits and single
    underscores); else :class:`FdoPinError` naming ``where`` (see :func:`fdo_pin.deploy.codegen.c_identifier`)."""
    if not isinstance(name, str) or not _FUNCTION_NAME.fullmatch(name) or name in ("null", "jac", "hess"):
        raise FdoPinError(where, f"{name!r} is not a valid function name (a letter, then letters, digits and "
                                 "single underscores)")
    return name


def _function(name: str, inputs: dict[str, SX], output_name: str, output: SX) -> CheckedFunction:
    """A named Function; ``ca.cse`` merges the subexpressions the recursions build twice."""
    return CheckedFunction(ca.Function(name, list(inputs.values()), [ca.cse(ca.densify(output))], list(inputs),
                                       [output_name]))


def forward_dynamics_function(tree: TreeModel, method: str, name: str = "ddq") -> ca.Function:
    """``ddq(q, v, tau)`` built with ``method`` ("aba" or "solve")."""
    q, v, tau = (SX.sym(label, tree.dof) for label in ("q", "v", "tau"))
    return _function(name, {"q": q, "v": v, "tau": tau}, "ddq", FORWARD_DYNAMICS_METHODS[method](tree, q, v, tau))


def dynamics_functions(robot: Robot, forward_dynamics_method: str | None = None, name_prefix: str = "") -> Dynamics:
    """Build M, C, g, nle, rnea and ddq for ``robot``'s nominal model.

    ``forward_dynamics_method=None`` builds ddq both ways and keeps the one with fewer
    instructions (the solve up to about a dozen joints, ABA beyond; both agree with ``pin.aba``).
    ``name_prefix`` prefixes each Function's name (the C symbol when generated). A ``robot`` that is
    not a :class:`~fdo_pin.model.robot.Robot`, an unknown method or a prefix CasADi refuses is refused
    with :class:`~fdo_pin.errors.FdoPinError`.
    """
    require_robot(robot)
    if forward_dynamics_method not in (None, *FORWARD_DYNAMICS_METHODS):
        raise FdoPinError(f"forward_dynamics_method {forward_dynamics_method!r}",
                          f"unknown; choose from {', '.join(FORWARD_DYNAMICS_METHODS)} (or None for the smaller)")
    if name_prefix:
        check_function_name(name_prefix + "M", f"name_prefix {name_prefix!r}")
    tree = TreeModel.from_robot(robot)
    n = tree.dof
    q, v, a = SX.sym("q", n), SX.sym("v", n), SX.sym("a", n)
    zeros = SX.zeros(n, 1)
    if forward_dynamics_method is None:
        candidates = {
            method: forward_dynamics_function(tree, method, name_prefix + "ddq") for method in FORWARD_DYNAMICS_METHODS
        }
        forward_dynamics_method = min(candidates, key=lambda m: candidates[m].n_instructions())
        ddq = candidates[forward_dynamics_method]
    else:
        ddq = forward_dynamics_function(tree, forward_dynamics_method, name_prefix + "ddq")
    return Dynamics(
        M=_function(name_prefix + "M", {"q": q}, "M", crba(tree, q)),
        C=_function(name_prefix + "C", {"q": q, "v": v}, "C", coriolis_matrix(tree, q, v)),
        g=_function(name_prefix + "g", {"q": q}, "g", rnea(tree, q, zeros, zeros)),
        nle=_function(name_prefix + "nle", {"q": q, "v": v}, "nle", rnea(tree, q, v, zeros)),
        rnea=_function(name_prefix + "rnea", {"q": q, "v": v, "a": a}, "tau", rnea(tree, q, v, a)),
        ddq=ddq,
        forward_dynamics_method=forward_dynamics_method,
    )
