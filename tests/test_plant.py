"""The plant: RK4 accuracy, the true-model mismatch, and automatic substeps."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from fdo_pin.disturbances import Friction
from fdo_pin.plant import Mismatch, Plant, automatic_substeps
from fdo_pin.robot import load_robot

from conftest import PAPER_URDF


def _energy(robot, q, v):
    data = robot.model.createData()
    mass_matrix = pin.crba(robot.model, data, q)
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    return 0.5 * v @ mass_matrix @ v + pin.computePotentialEnergy(robot.model, data, q)


def test_rk4_conserves_energy_without_friction_or_torque():
    robot = load_robot("ur5")
    plant = Plant(robot, substeps=2)
    q, v = np.array([0.3, -1.0, 1.2, 0.1, 0.4, 0.0]), np.zeros(6)
    start = _energy(robot, q, v)
    for k in range(1000):
        q, v, _ = plant.advance(q, v, np.zeros(6), k * 1e-3, 1e-3)
    assert abs(_energy(robot, q, v) - start) < 1e-6 * max(1.0, abs(start))
    assert np.abs(v).max() > 0.5  # it did move


def test_mismatch_changes_the_true_model_only():
    nominal = load_robot(PAPER_URDF)
    true = Mismatch(last_link_mass_scale=1.2, payload_kg=0.5, armature_scale=2.0).apply(nominal)
    assert np.isclose(true.model.inertias[2].mass, 1.5 * 1.2 + 0.5)
    assert np.allclose(true.armature, [10.0, 10.0])
    assert nominal.model.inertias[2].mass == 1.5 and nominal.armature.tolist() == [5.0, 5.0]


def test_automatic_substeps_follow_the_friction_stiffness():
    robot = load_robot("panda")
    light = Friction(np.zeros(7), np.full(7, 0.5))
    q = np.array([0, 0, 0, -1.5, 0, 1.5, 0.0])
    substeps = automatic_substeps(robot, light, q, 1e-3)
    data = robot.model.createData()
    mass_matrix = pin.crba(robot.model, data, q)
    inverse = np.diag(np.linalg.inv(np.triu(mass_matrix) + np.triu(mass_matrix, 1).T))
    rate = np.max(light.stiffness() * inverse)
    assert rate * 1e-3 / substeps <= 0.25 < rate * 1e-3 / (substeps - 1)
    assert automatic_substeps(robot, None, q, 1e-3) == 1
