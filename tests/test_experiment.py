"""Default gains on arms nobody tuned: the `stress` scenario on UR5 and the 7-DOF Panda."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import needs_c_compiler

from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario

pytestmark = [needs_c_compiler, pytest.mark.slow]


def _stress(name, controller):
    robot = load_robot(name)
    outcome = run(robot, controller, make_scenario(robot, "stress"), plant="native")
    return robot, outcome


@pytest.fixture(scope="module", params=["ur5", "panda"])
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
