"""Spatial algebra on CasADi SX against Pinocchio's own (SE3, Motion, Force, Inertia) at random values."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from fdo_pin.model.spatial import (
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


def value(expression) -> np.ndarray:
    """A constant SX expression (no free symbol) as an array."""
    return np.asarray(ca.evalf(expression), dtype=float)


def sx(array) -> ca.SX:
    return ca.SX(ca.DM(np.asarray(array, dtype=float)))


@pytest.fixture(params=range(3))
def draw(request):
    """Pinocchio's random placement, two motions, a force and a rigid inertia, and the same values in SX."""
    pin.seed(request.param)  # Pinocchio's Random() draws from its own generator
    placement, motion, other, force = pin.SE3.Random(), pin.Motion.Random(), pin.Motion.Random(), pin.Force.Random()
    inertia = pin.Inertia.Random()
    ours = {"placement": Placement(sx(placement.rotation), sx(placement.translation.reshape(3, 1))),
            "motion": motion_from_vector(sx(motion.vector)), "other": motion_from_vector(sx(other.vector)),
            "force": force_from_vector(sx(force.vector)),
            "inertia": Inertia.from_com(inertia.mass, inertia.lever, inertia.inertia)}
    return {"placement": placement, "motion": motion, "other": other, "force": force, "inertia": inertia}, ours


def close(ours, theirs):
    assert np.allclose(value(ours).ravel(), np.asarray(theirs).ravel(), rtol=1e-12, atol=1e-12)


def test_cross_products_and_power(draw):
    pin_, ours = draw
    close(ours["motion"].cross(ours["other"]).vector(), pin_["motion"].cross(pin_["other"]).vector)
    close(ours["motion"].cross_force(ours["force"]).vector(), pin_["motion"].cross(pin_["force"]).vector)
    close(ours["force"].dot(ours["motion"]), pin_["force"].dot(pin_["motion"]))
    close((ours["motion"] + ours["other"]).vector(), (pin_["motion"] + pin_["other"]).vector)
    close(ours["motion"].scaled(2.5).vector(), 2.5 * pin_["motion"].vector)
    close((ours["force"] + force_from_vector(sx(np.arange(6.0)))).vector(), pin_["force"].vector + np.arange(6.0))
    close(ca.mtimes(motion_cross_matrix(ours["motion"]), ours["other"].vector()), pin_["motion"].cross(pin_["other"]).vector)
    close(ca.mtimes(force_cross_matrix(ours["motion"]), ours["force"].vector()), pin_["motion"].cross(pin_["force"]).vector)
    close(force_cross_matrix(ours["motion"]), -value(motion_cross_matrix(ours["motion"])).T)
    # [h×̄] m = m ×* h
    close(ca.mtimes(momentum_cross_matrix(ours["force"]), ours["motion"].vector()),
          pin_["motion"].cross(pin_["force"]).vector)


def test_placements_act_as_pinocchios_se3(draw):
    pin_, ours = draw
    placement = ours["placement"]
    close(placement.act_inv_motion(ours["motion"]).vector(), pin_["placement"].actInv(pin_["motion"]).vector)
    close(placement.act_force(ours["force"]).vector(), pin_["placement"].act(pin_["force"]).vector)
    close(placement.force_matrix(), pin_["placement"].toDualActionMatrix())
    close(placement.inverse_motion_matrix(), pin_["placement"].inverse().toActionMatrix())
    moved = placement.act_inertia(ours["inertia"])
    close(moved.matrix(), pin_["placement"].act(pin_["inertia"]).matrix())


def test_inertias_give_pinocchios_momentum_and_add_linearly(draw):
    pin_, ours = draw
    inertia = ours["inertia"]
    close(inertia.matrix(), pin_["inertia"].matrix())
    close(inertia.apply(ours["motion"]).vector(), (pin_["inertia"] * pin_["motion"]).vector)
    close((inertia + inertia).matrix(), (pin_["inertia"] + pin_["inertia"]).matrix())
    assert value(inertia.m).item() == pytest.approx(pin_["inertia"].mass, rel=1e-15)


def test_the_axis_rotation_is_rodrigues_as_pinocchio_computes_it():
    axis = np.array([0.6, 0.0, 0.8])
    for angle in (0.0, 0.3, -2.0, np.pi):
        close(axis_rotation(axis, ca.SX(angle)), pin.AngleAxis(angle, axis).matrix())


def test_a_motion_and_a_force_are_their_halves():
    m, f = Motion(sx([[1], [2], [3]]), sx([[4], [5], [6]])), Force(sx([[7], [8], [9]]), sx([[1], [0], [0]]))
    assert value(m.vector()).ravel().tolist() == [1, 2, 3, 4, 5, 6]
    assert value(f.vector()).ravel().tolist() == [7, 8, 9, 1, 0, 0]
    assert value(f.dot(m)).item() == 7 + 16 + 27 + 4
