"""Scenarios: the paper's settings, the stress trajectory, and validated overrides."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER_URDF

from fdo_pin.config import override_scenario
from fdo_pin.errors import FdoPinError
from fdo_pin.robot import load_robot
from fdo_pin.scenarios import make_scenario


def test_paper_scenario_is_section_6():
    robot = load_robot(PAPER_URDF)
    scenario = make_scenario(robot, "paper")
    assert scenario.duration == 10.0 and scenario.dt == 1e-3 and scenario.rms_samples == 641
    assert np.allclose(scenario.q0, 0.1) and np.allclose(scenario.v0, 0)
    q, _, _ = scenario.trajectory.evaluate(np.array([1.25]))
    assert np.allclose(q, math.sin(0.2 * math.pi * 1.25))
    assert np.allclose(scenario.friction.viscous, 2.0) and np.allclose(scenario.friction.coulomb, 1.0)
    assert scenario.edges() == [1.0, 3.0, 5.0, 7.0, 9.0]
    assert np.allclose(scenario.external[0].amplitude, 5.0)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_stress_spans_a_radian_on_every_joint_within_limits_in_five_seconds(name):
    robot = load_robot(name)
    scenario = make_scenario(robot, "stress")
    q, v, _ = scenario.trajectory.evaluate(np.linspace(0, 5, 2001))
    assert scenario.duration == 5.0
    assert np.all(q.max(axis=0) - q.min(axis=0) >= 1.0 - 1e-12)
    assert np.all(q >= robot.position_lower) and np.all(q <= robot.position_upper)
    assert np.all(np.abs(v) <= robot.velocity_limit)
    assert scenario.mismatch.last_link_mass_scale == 1.2 and scenario.friction is not None
    assert np.isclose(scenario.external[0].amplitude[-1], 5.0)  # the 5 N·m step, also on the last joint


@pytest.mark.parametrize(
    "settings, message",
    [({"duration": 0.0}, "duration must be positive"), ({"dt": -1e-3}, "dt must be positive"),
     ({"duration": float("nan")}, "finite number"), ({"substeps": 1.5}, "positive integer"),
     ({"dt": 20.0}, "exceeds the duration"), ({"speed": 1}, "unknown scenario setting")],
)
def test_overrides_are_validated(settings, message):
    scenario = make_scenario(load_robot(PAPER_URDF), "paper")
    with pytest.raises(FdoPinError, match=message):
        override_scenario(scenario, settings, "run.toml")


def test_unknown_scenario_is_refused():
    with pytest.raises(FdoPinError, match="unknown scenario"):
        make_scenario(load_robot(PAPER_URDF), "moon")
