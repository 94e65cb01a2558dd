"""The synthetic serial chains of the scaling benchmarks, read back by Pinocchio."""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from fdo_pin.model.robot import load_robot
from fdo_pin.model.synthetic import serial_chain_urdf


@pytest.mark.parametrize("dof", [1, 7])
def test_a_chain_has_its_joints_axes_limits_and_rod_inertias(tmp_path, dof):
    text = serial_chain_urdf(dof, seed=3)
    assert text == serial_chain_urdf(dof, seed=3) and text != serial_chain_urdf(dof, seed=4)  # seeded
    model = pin.buildModelFromXML(text)
    assert model.nq == model.nv == dof and [model.names[i] for i in range(1, dof + 1)] == [
        f"joint{i}" for i in range(1, dof + 1)]
    axes = [model.joints[i].shortname() for i in range(1, dof + 1)]
    assert axes == ["JointModelRZ", "JointModelRY", "JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRY",
                    "JointModelRX"][:dof]
    assert np.all(model.effortLimit == 100.0) and np.all(model.upperPositionLimit == 2.5)
    for inertia in model.inertias[1:]:
        assert 0.5 <= inertia.mass <= 2.0
        rod = inertia.inertia
        assert rod[0, 0] == rod[1, 1] > rod[2, 2] > 0 and np.all(np.linalg.eigvalsh(rod) > 0)  # a uniform rod
    path = tmp_path / "chain.urdf"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # fdo-pin reads it without a note or a refusal
        assert load_robot(path).dof == dof
