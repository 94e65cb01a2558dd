"""Scenarios: the paper's settings, the stress trajectory, and validated overrides."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER_URDF
from hypothesis import given, settings
from hypothesis import strategies as st

from fdo_pin.config import override_scenario
from fdo_pin.errors import FdoPinError
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario, required_torque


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
     ({"dt": 0.5, "duration": 0.1}, "exceeds the duration"), ({"speed": 1}, "unknown scenario setting")],
)
def test_overrides_are_validated(settings, message):
    scenario = make_scenario(load_robot(PAPER_URDF), "paper")
    with pytest.raises(FdoPinError, match=message):
        override_scenario(scenario, settings, "run.toml")


def test_unknown_scenario_is_refused():
    with pytest.raises(FdoPinError, match="unknown scenario"):
        make_scenario(load_robot(PAPER_URDF), "moon")


RANDOM_ROBOTS = {name: load_robot(name) for name in ("paper_2dof", "ur5", "panda", "paper_3joint")}


def _random_arrays(scenario) -> list[np.ndarray]:
    step = scenario.external[0]
    return [scenario.trajectory.waypoints, scenario.trajectory.times, scenario.q0, step.amplitude,
            np.array([step.start, step.duration, scenario.mismatch.last_link_mass_scale, scenario.noise.position_std,
                      scenario.noise.velocity_std, scenario.noise.seed]), scenario.friction.viscous]


def test_a_random_scenario_is_reproduced_from_its_seed_and_seeds_differ():
    robot = RANDOM_ROBOTS["ur5"]
    first, again, other = (make_scenario(robot, "random", seed=seed) for seed in (11, 11, 12))
    assert all(np.array_equal(a, b) for a, b in zip(_random_arrays(first), _random_arrays(again)))
    assert first.notes == again.notes and first.seed == 11
    assert not np.array_equal(first.q0, other.q0) and first.notes != other.notes
    with pytest.raises(FdoPinError, match="non-negative integer"):
        make_scenario(robot, "random", seed=-1)


@settings(max_examples=30, deadline=None)
@given(name=st.sampled_from(sorted(RANDOM_ROBOTS)), seed=st.integers(0, 2**32 - 1))
def test_every_random_draw_is_inside_the_limits_and_its_disturbance_within_the_caps(name, seed):
    robot = RANDOM_ROBOTS[name]
    scenario = make_scenario(robot, "random", seed=seed)
    drawn = scenario.notes["drawn"]
    assert 0.7 <= scenario.mismatch.last_link_mass_scale <= 1.3 and 0.0 <= drawn["friction_scale"] <= 3.0
    assert 0 <= scenario.noise.position_std <= 1e-5 and 0 <= scenario.noise.velocity_std <= 1e-3
    step = scenario.external[0]
    assert 1.0 <= step.start <= 3.5 and 0.1 <= step.duration <= 1.0 and 2 <= drawn["segments"] <= 4
    times = np.linspace(0.0, scenario.duration, 2001)
    q, v, _ = scenario.trajectory.evaluate(times)
    low, high = robot.position_range()
    assert np.all(q >= low) and np.all(q <= high)
    assert np.all(np.abs(v) <= 0.8 * robot.velocity_limit + 1e-12)  # below the velocity limits
    assert np.all(scenario.q0 >= low) and np.all(scenario.q0 <= high)
    assert np.all(np.abs(scenario.q0 - q[0]) <= 0.1 + 1e-12) and np.allclose(scenario.v0, 0.0)
    required = required_torque(robot, scenario.trajectory, scenario.friction, scenario.duration)
    assert np.all(required <= 0.7 * robot.effort_limit + 1e-9)  # the reference itself needs ≤ 70 % of each limit
    amplitude = np.abs(step.amplitude)
    assert np.all(amplitude <= 5.0 + 1e-12)
    assert np.all(amplitude <= 0.5 * (robot.effort_limit - required.max(axis=0)) + 1e-9)  # within the headroom
    path = scenario.trajectory.evaluate(np.linspace(0.0, scenario.duration, 21))[0]
    accelerations = [np.linalg.solve(robot.mass_matrix(configuration), step.amplitude) for configuration in path]
    assert np.max(np.abs(accelerations)) <= 1000.0 * (1 + 1e-9)  # ≤ 1000 rad/s² through M0⁻¹, coupling included


@pytest.mark.parametrize("name", ["baxter_left_arm", "talos_left_arm", "panda"])
def test_section7_starts_at_the_centre_inside_the_limits_on_a_reference_the_actuators_can_follow(name):
    """Pinocchio's inverse dynamics along the whole 80 s reference (every 20 ms, not the 41 samples the
    scenario sizes it on): every joint the reference moves needs at most 70 % of its effort limit, with
    some slack for the peaks between those samples (unshrunk, from q = 0, Baxter's and Talos's arms
    would need 115 % and 121 %)."""
    import pinocchio as pin

    from fdo_pin.sim.scenarios import centre

    robot = load_robot(name)
    scenario = make_scenario(robot, "section7")
    assert np.array_equal(scenario.q0, centre(robot)) and np.array_equal(scenario.trajectory.waypoints[0], scenario.q0)
    q, v, a = scenario.trajectory.evaluate(np.linspace(0.0, 80.0, 4001))
    low, high = robot.position_range()
    assert np.all(q >= low - 1e-12) and np.all(q <= high + 1e-12)
    data = robot.model.createData()
    torque = np.array([pin.rnea(robot.model, data, robot.pinocchio_q(x), y, z) for x, y, z in zip(q, v, a)])
    needed = np.abs(torque + scenario.friction.viscous * v) + scenario.friction.coulomb
    moving = np.ptp(q, axis=0) > 0
    assert moving.sum() >= robot.dof - 1  # only a joint that cannot break away from its friction is held
    assert np.all(needed[:, moving] <= 0.75 * robot.effort_limit[moving])


def test_section7_on_the_paper_arm_is_the_paper_reference_from_zero():
    robot = load_robot("paper_3joint", lock={"joint3": 0.0})
    scenario = make_scenario(robot, "section7")
    rng = np.random.default_rng(7)
    expected = rng.uniform(-0.5, 0.5, (9, 2)) * 1.0
    expected[0] = 0.0
    assert np.allclose(scenario.trajectory.waypoints, expected) and np.allclose(scenario.q0, 0.0)
    assert scenario.dt == 3e-3 and scenario.duration == 80.0 and scenario.external[0].start == 40.0
