"""The simulated robot: Pinocchio's numeric ABA on the *true* model, integrated by fixed-step RK4.

The plant is not the controller's model: the true model may carry a payload, scaled masses or
armature, friction and external torques the controller never sees. The control torque is held
for the control period (zero-order hold); the plant takes ``substeps`` RK4 steps inside it.
External torques (square wave, step) are held over each RK4 substep, sampled at its start, so an
edge on a substep boundary is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from .disturbances import Friction, SquareWave, Step
from .robot import Robot

SUBSTEP_STIFFNESS_TARGET = 0.25  # largest |λ h_sub| accepted for RK4 (stability limit ≈ 2.8)


@dataclass(frozen=True)
class Mismatch:
    """How the true robot differs from the nominal one the controller knows."""

    payload_kg: float = 0.0  # point mass added at the last link's centre of mass
    last_link_mass_scale: float = 1.0  # the paper's config B: true m2 = 1.2 × nominal
    mass_scale: float = 1.0  # every link's mass and inertia
    armature_scale: float = 1.0

    def apply(self, robot: Robot) -> Robot:
        """A copy of ``robot`` whose model is the true one."""
        model = pin.Model(robot.model)
        for i in range(1, model.njoints):
            model.inertias[i] = _scaled_inertia(model.inertias[i], self.mass_scale)
        last = model.njoints - 1
        model.inertias[last] = _scaled_inertia(model.inertias[last], self.last_link_mass_scale)
        if self.payload_kg > 0:
            lever = model.inertias[last].lever
            model.inertias[last] = model.inertias[last] + pin.Inertia(self.payload_kg, lever, np.zeros((3, 3)))
        model.armature = robot.armature * self.armature_scale
        return replace(robot, model=model, armature=np.array(model.armature))


def _scaled_inertia(inertia: pin.Inertia, scale: float) -> pin.Inertia:
    return pin.Inertia(inertia.mass * scale, inertia.lever, inertia.inertia * scale)


@dataclass
class Plant:
    """True robot + disturbances; :meth:`advance` integrates one control period."""

    robot: Robot  # the true robot (see Mismatch.apply)
    friction: Friction | None = None
    external: tuple[SquareWave | Step, ...] = ()
    substeps: int = 1
    _data: pin.Data = field(init=False, repr=False)
    _continuous: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._data = self.robot.model.createData()
        self._continuous = self.robot.model.nq != self.robot.model.nv

    def external_torque(self, t: float) -> np.ndarray:
        total = np.zeros(self.robot.dof)
        for disturbance in self.external:
            total += disturbance.torque(t)
        return total

    def acceleration(self, q: np.ndarray, v: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """``q̈ = M⁻¹(q) (torque − D_friction(q̇) − C q̇ − G)`` on the true model (rad/s²).

        ``torque`` is the applied torque minus external disturbances (N·m).
        """
        if self.friction is not None:
            torque = torque - self.friction.torque(v)
        q_pin = self.robot.pinocchio_q(q) if self._continuous else q
        return pin.aba(self.robot.model, self._data, q_pin, v, torque)

    def advance(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, t: float, dt: float):
        """Integrate ``[t, t + dt]`` with τ held; return ``(q, v, q̈ at t)``."""
        h = dt / self.substeps
        half, sixth = 0.5 * h, h / 6.0
        acceleration = self.acceleration
        first_acceleration = None
        for k in range(self.substeps):
            torque = tau - self.external_torque(t + k * h) if self.external else tau
            a1 = acceleration(q, v, torque).copy()  # pin.aba returns a view of its data, reused per call
            if first_acceleration is None:
                first_acceleration = a1
            v2 = v + half * a1
            a2 = acceleration(q + half * v, v2, torque).copy()
            v3 = v + half * a2
            a3 = acceleration(q + half * v2, v3, torque).copy()
            v4 = v + h * a3
            a4 = acceleration(q + h * v3, v4, torque)
            q = q + sixth * (v + 2.0 * (v2 + v3) + v4)
            v = v + sixth * (a1 + 2.0 * (a2 + a3) + a4)
        return q, v, first_acceleration


def automatic_substeps(robot: Robot, friction: Friction | None, q0: np.ndarray, dt: float) -> int:
    """RK4 substeps per control period so that ``|λ| h_sub ≤ 0.25`` for the friction's stiffness.

    Smoothed Coulomb friction on a light joint is stiff: ``λ ≈ (η_v + μ_c/v_s) / M_ii``. Doubling
    the substeps beyond this changes no reported figure (tested).
    """
    if friction is None:
        return 1
    data = robot.model.createData()
    mass_matrix = pin.crba(robot.model, data, robot.pinocchio_q(q0))
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    inverse_diagonal = np.diag(np.linalg.inv(mass_matrix))
    rate = float(np.max(friction.stiffness() * inverse_diagonal))
    return max(1, math.ceil(rate * dt / SUBSTEP_STIFFNESS_TARGET))
