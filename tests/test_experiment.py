"""Default gains on arms nobody tuned (the `stress` scenario on UR5 and the 7-DOF Panda), and the
run spec every command builds its runs from (:mod:`fdo_pin.sim.runspec`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import needs_c_compiler

from fdo_pin.control.controllers import build_controller
from fdo_pin.control.design import command_delay, operating_range
from fdo_pin.control.gains import controller_values
from fdo_pin.deploy.codegen import controller_prefix
from fdo_pin.errors import FdoPinError
from fdo_pin.experiment import run, run_resolved
from fdo_pin.model.hardware import Hardware
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.runspec import RobotSource, RunSpec, clear_caches, resolve_run
from fdo_pin.sim.scenarios import make_scenario

slow_native = [needs_c_compiler, pytest.mark.slow]


def _stress(name, controller):
    robot = load_robot(name)
    outcome = run(robot, controller, make_scenario(robot, "stress"), plant="native")
    return robot, outcome


@pytest.fixture(scope="module", params=[pytest.param(name, marks=slow_native) for name in ("ur5", "panda")])
def stress_runs(request):
    return {c: _stress(request.param, c) for c in ("fdo-ntsmc", "ntsmc", "pd")}


def test_fdo_ntsmc_holds_the_error_bounds_on_every_joint(stress_runs):
    robot, outcome = stress_runs["fdo-ntsmc"]
    summary = outcome.summary
    assert max(summary["max_abs_error_steady"]) <= 1e-3, summary["max_abs_error_steady"]
    assert max(summary["max_abs_error_after_1s"]) <= 5e-3, summary["max_abs_error_after_1s"]


def test_torques_stay_within_limits_and_nothing_is_nan(stress_runs):
    for robot, outcome in stress_runs.values():
        signals = outcome.record.signals
        assert np.all(np.abs(signals["tau"]) <= robot.effort_limit + 1e-12)
        for name in ("q", "v", "tau", "tau_command", "td"):
            assert np.all(np.isfinite(signals[name])), name


def test_fdo_ntsmc_rms_beats_ntsmc_and_pd_on_every_joint(stress_runs):
    rms = {name: np.array(outcome.summary["rms"]) for name, (_, outcome) in stress_runs.items()}
    assert np.all(rms["fdo-ntsmc"] < rms["ntsmc"]), rms
    assert np.all(rms["fdo-ntsmc"] < rms["pd"]), rms


DRIVE = Hardware(latency_s=2e-3, velocity="difference", encoder_bits=16, source="test drive")


def _spec(robot, **changes) -> RunSpec:
    """FDO-NTSMC on ``robot`` (the paper's arm), with a [controller] table, a narrowed operating
    range and a late drive."""
    where = operating_range(load_robot("paper_2dof"), {"velocity_max": 1.5}, "range.toml")
    fields = {"robot": robot, "controller": "fdo-ntsmc", "overrides": {"fdo-ntsmc": {"k": 30.0}},
              "source": "gains.toml", "where": where, "hardware": DRIVE, "plant": "pinocchio", "backend": "casadi"}
    return RunSpec(**{**fields, **changes})


def test_a_spec_resolves_to_the_controller_and_gains_built_by_hand():
    robot = load_robot("paper_2dof")
    spec = _spec(robot)
    resolved = resolve_run(spec, 1e-3)
    delay = command_delay(robot, 1e-3, DRIVE)
    assert delay > 0  # the late drive makes the observer wait for its torque
    by_hand = build_controller(robot, "fdo-ntsmc", function_name=controller_prefix(robot, "fdo-ntsmc"),
                               command_delay=delay)
    expected = controller_values(robot, by_hand, 1e-3, spec.overrides, "gains.toml", spec.where, DRIVE)
    assert resolved.robot is robot and resolved.controller.state_size == by_hand.state_size
    assert resolved.values.keys() == expected.keys()
    assert all(np.array_equal(resolved.values[key], expected[key]) for key in expected)
    assert np.all(resolved.values["k"] == 30.0) and resolved.step == (None, "casadi", None)


def test_a_spec_resolved_twice_gives_the_same_design_and_controller(monkeypatch):
    import fdo_pin.control.gains as gains

    robot = load_robot("paper_2dof")
    clear_caches()
    first = resolve_run(_spec(robot), 1e-3)
    designs = []
    design = gains.controller_values
    monkeypatch.setattr(gains, "controller_values", lambda *args: designs.append(args) or design(*args))
    again = resolve_run(_spec(robot, overrides={"fdo-ntsmc": {"k": 30.0}}), 1e-3)  # equal, not the same objects
    assert designs == [] and again.controller is first.controller
    assert all(np.array_equal(again.values[key], first.values[key]) for key in first.values)
    again.values["k"] = np.zeros(2)  # a copy each time: the kept design is untouched
    assert np.all(resolve_run(_spec(robot), 1e-3).values["k"] == 30.0)
    other = resolve_run(_spec(robot, overrides={"fdo-ntsmc": {"k": 40.0}}), 2e-3)  # another table and period
    assert len(designs) == 1 and float(other.values["control_period"][0]) == 2e-3 and np.all(other.values["k"] == 40.0)


def test_a_spec_from_a_source_resolves_as_the_loaded_robot():
    robot = load_robot("paper_2dof")
    by_source = resolve_run(_spec(RobotSource("paper_2dof")), 1e-3)
    loaded = resolve_run(_spec(robot), 1e-3)
    assert by_source.robot is not robot and by_source.robot.joint_names == robot.joint_names
    assert all(np.array_equal(by_source.values[key], loaded.values[key]) for key in loaded.values)


def test_a_resolved_run_is_the_run_that_run_makes():
    robot = load_robot("paper_2dof")
    scenario = replace(make_scenario(robot, "stress"), duration=0.3, hardware=DRIVE)
    spec = _spec(robot, overrides={}, source="config", where=None)
    direct = run(robot, "fdo-ntsmc", scenario, plant="pinocchio").summary
    assert run_resolved(resolve_run(spec, scenario.dt), scenario).summary == direct


def test_a_run_resolved_for_one_period_refuses_a_scenario_at_another():
    robot = load_robot("paper_2dof")
    scenario = replace(make_scenario(robot, "stress"), duration=0.3)
    with pytest.raises(FdoPinError, match=r"^scenario: runs at dt = 0.001 s, but its run was resolved for 0.002 s$"):
        run_resolved(resolve_run(_spec(robot), 2e-3), scenario)


@pytest.mark.parametrize("changes, source, problem", [
    ({"robot": "paper_2dof"}, "robot 'paper_2dof'", "not a Robot"),
    ({"controller": "nope"}, "nope", "unknown controller"),
    ({"where": "all"}, "where", "must be an OperatingRange"),
    ({"hardware": {"latency_s": 1e-3}}, "hardware", "must be a Hardware"),
    ({"plant": "gazebo"}, "gazebo", "unknown plant"),
    ({"backend": "fortran"}, "fortran", "unknown backend"),
    ({"rule_base": "half-state"}, "half-state", "unknown rule base"),
])
def test_a_bad_field_of_a_spec_is_refused_naming_it(changes, source, problem):
    with pytest.raises(FdoPinError) as caught:
        _spec(**{"robot": load_robot("paper_2dof"), **changes})
    assert caught.value.source == source and problem in caught.value.problem, caught.value


def test_gains_a_spec_cannot_have_are_refused_naming_their_source():
    robot = load_robot("paper_2dof")
    with pytest.raises(FdoPinError) as caught:
        resolve_run(_spec(robot, overrides={"sigma": 1e9}), 1e-3)
    assert caught.value.source == "gains.toml" and "sigma" in caught.value.problem
    with pytest.raises(FdoPinError) as caught:
        resolve_run(_spec(robot, overrides=[("k", 1.0)]), 1e-3)
    assert caught.value.source == "gains.toml" and "must be a table of gains" in caught.value.problem
