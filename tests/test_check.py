"""The robustness battery: its scenarios, its tolerance, a reduced battery on three arms, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from fdo_pin.campaigns.check import TASKS, loaded_poses, run_battery
from fdo_pin.campaigns.paper import PAPER_GAINS
from fdo_pin.cli import main
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot

BY_NAME = {task.name: task for task in TASKS}


def _gravity(robot, q):
    return pin.computeGeneralizedGravity(robot.model, robot.model.createData(), robot.pinocchio_q(q))


@pytest.mark.parametrize("target", ["ur5", "panda"])
def test_loaded_poses_are_as_loaded_as_the_arm_gets_and_point_opposite_ways(target):
    robot = load_robot(target)
    first, second = loaded_poses(robot)
    rng = np.random.default_rng(5)

    def load(q):
        return np.sum((_gravity(robot, q) / robot.effort_limit) ** 2)

    fresh = max(load(robot.sample_configuration(rng)) for _ in range(64))
    assert load(first) >= 0.9 * fresh and load(second) >= 0.5 * fresh
    assert _gravity(robot, first) @ _gravity(robot, second) < 0
    assert np.all(np.abs(_gravity(robot, first)) <= 0.8 * robot.effort_limit)


def test_the_fast_move_stays_within_80_percent_of_the_velocity_limits():
    robot = load_robot("panda")
    scenario = BY_NAME["fast-move"].scenario(robot)
    times = np.arange(scenario.steps + 1) * scenario.dt
    _, v_ref, a_ref = scenario.trajectory.evaluate(times)
    peak = np.abs(v_ref).max(axis=0)
    assert np.all(peak <= 0.8 * robot.velocity_limit + 1e-9)
    assert np.any(peak >= 0.79 * robot.velocity_limit) or np.abs(a_ref).max() > 1.0  # it is fast on some joint


def test_the_tolerance_grows_with_the_square_of_the_control_period():
    robot = load_robot("paper_2dof")
    for name, expected in (("stress", 5e-3), ("period-2ms", 2e-2), ("period-4ms", 8e-2)):
        task = BY_NAME[name]
        assert task.tolerance(task.scenario(robot)) == pytest.approx(expected)


def _runner(robot, controller, scenario):
    return run(robot, controller, scenario)


@pytest.mark.parametrize("target, tasks", [
    ("paper_2dof", ("hold-loaded-a", "fast-move", "period-4ms")),
    ("ur5", ("paper", "encoder-17bit", "payload-minus-30")),
    ("so100", ("friction-3x", "payload-plus-30", "sensor-noise")),
])
@pytest.mark.slow
def test_a_reduced_battery_passes_with_the_default_gains(target, tasks):
    robot = load_robot(target)
    results = run_battery(robot, "fdo-ntsmc", _runner, tuple(BY_NAME[name] for name in tasks))
    for result in results:
        assert result.passed, result
        assert 0 < result.max_abs_error_after_1s <= result.tolerance


def test_check_cli_prints_strict_json_and_exits_1_when_a_task_fails(capfd):
    status = main(["check", "paper_2dof", "--task", "hold-loaded-a", "--controller", "fdo-ntsmc",
                   "--controller", "pd", "--config", str(PAPER_GAINS), "--json"])  # the paper's gains
    out, _ = capfd.readouterr()
    document = json.loads(out, parse_constant=lambda token: pytest.fail(f"non-strict JSON token {token}"))
    verdicts = {entry["controller"]: entry["passed"] for entry in document["controllers"]}
    assert verdicts == {"fdo-ntsmc": True, "pd": False}  # the paper's PD, without gravity compensation, sags
    assert status == 1 and document["passed"] is False
    assert document["controllers"][1]["tasks"][0]["max_abs_error_after_1s"] > 5e-3


def test_check_cli_refuses_an_unknown_task_in_one_line(capfd):
    assert main(["check", "paper_2dof", "--task", "juggle"]) == 2
    _, err = capfd.readouterr()
    assert err.strip().splitlines() == [err.strip()] and "juggle: unknown task" in err


@pytest.mark.parametrize("make_args, message", [
    (lambda tmp: ["--config", _config(tmp, "[controller]\nk = nan\n")], "nan.toml: [controller] parameter 'k' is NaN"),
    (lambda tmp: ["--config", _config(tmp, "[controller]\nkk = 3\n")], "nan.toml: [controller] unknown parameter 'kk'"),
    (lambda tmp: ["--rule-base", "bogus"], "bogus: unknown rule base; choose from full-state, per-joint"),
    (lambda tmp: ["--log-dir", "/proc/fdo-pin-logs"], "/proc/fdo-pin-logs: cannot create the folder"),
])
def test_check_refuses_input_that_is_wrong_for_every_task_before_running_any(capfd, tmp_path, make_args, message):
    """Bad input is exit 2 in one line, not 13 failed tasks (exit 1)."""
    status = main(["check", "paper_2dof", *make_args(tmp_path), "--json"])
    out, err = capfd.readouterr()
    assert (status, out) == (2, "") and len(err.splitlines()) == 1
    assert err.startswith("fdo-pin: ") and message in err


def _config(folder, text):
    path = folder / "nan.toml"
    path.write_text(text)
    return str(path)


# --- the drive: what an engineer asks before the arm moves, chatter, the soft start ------------------------------

from dataclasses import replace  # noqa: E402
from types import SimpleNamespace  # noqa: E402

from fdo_pin.campaigns.check import CHATTER_FRACTION, joint_report, run_task  # noqa: E402
from fdo_pin.control.controllers import build_controller  # noqa: E402
from fdo_pin.control.design import full_range  # noqa: E402
from fdo_pin.control.gains import controller_values  # noqa: E402
from fdo_pin.model.hardware import Hardware  # noqa: E402


def test_the_joint_report_matches_the_linear_law_and_the_saturation_by_hand():
    """At rest with a 1 mrad error e on joint i: Δτ_i = M0_ii ((k + c e) e + ε/(1 + c e) sat(e/φ)) (+ the change of
    gravity), the e^[g/h] term being negligible there; a joint saturates where G_i + M0_ii (k e + ε) reaches its limit."""
    robot = load_robot("ur5")
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    rows = joint_report(robot, controller, values, Hardware(), 1e-3)
    where = full_range(robot)
    q = 0.5 * (where.position_lower + where.position_upper)
    data = robot.model.createData()
    for i, row in enumerate(rows):
        shifted = q.copy()
        shifted[i] += 1e-3
        mass = robot.mass_matrix(shifted, data)[i, i]
        k, epsilon, phi = values["k"][i], values["epsilon"][i], values["phi"][i]
        gravity = _gravity(robot, shifted)[i] - _gravity(robot, q)[i]
        c = values["c"][0]  # eq. 20 with ‖e‖₁ = 1 mrad; s ≈ e at rest (e^[g/h]/α is 1e-7 of it)
        reaching = (k + c * 1e-3) * 1e-3 + epsilon / (1 + c * 1e-3) * min(1.0, 1e-3 / phi)
        assert row["torque_per_mrad"] == pytest.approx(abs(gravity - mass * reaching), rel=1e-4)
        limit = robot.effort_limit[i]
        by_hand = ((limit - abs(_gravity(robot, q)[i])) / robot.mass_matrix(q, data)[i, i] - epsilon) / k
        assert row["saturation_error_rad"] == pytest.approx(by_hand, rel=0.05)
        assert row["delay_margin_s"] > 0


def _fake_run(hf_fraction):
    def run(robot, name, scenario):
        n = robot.dof
        return SimpleNamespace(summary={"max_abs_error_after_1s": [1e-4] * n, "joints": list(robot.joint_names),
                                        "rms": [1e-5] * n, "saturated_fraction": 0.0,
                                        "torque_hf_rms": list(hf_fraction * robot.effort_limit)})
    return run


def test_a_task_fails_on_chatter_and_one_whose_period_the_drive_cannot_refresh_at_does_not_apply():
    robot = load_robot("ur5")
    stress = BY_NAME["stress"]
    assert run_task(robot, "fdo-ntsmc", stress, _fake_run(0.5 * CHATTER_FRACTION)).passed
    chattering = run_task(robot, "fdo-ntsmc", stress, _fake_run(1.5 * CHATTER_FRACTION))
    assert not chattering.passed and chattering.torque_hf_fraction == pytest.approx(1.5 * CHATTER_FRACTION)
    seen = []
    three_ms = Hardware(feedback_period_s=3e-3)
    run_task(robot, "fdo-ntsmc", stress, lambda r, n, scenario: seen.append(scenario) or _fake_run(0.0)(r, n, scenario),
             three_ms)
    assert seen[0].hardware == three_ms  # every task runs on the declared drive
    skipped = run_task(robot, "fdo-ntsmc", BY_NAME["period-2ms"], _fake_run(0.0), three_ms)
    assert skipped.passed and not skipped.applies and "not a multiple" in skipped.stopped


def test_the_offset_start_begins_0_2_rad_away_and_the_soft_start_asks_for_no_torque_step():
    """The soft-started reference begins at the measured state: the first command equals the same controller's
    command with no error at all (the model's own torque), while the unsoftened start asks for a large step."""
    robot = load_robot("ur5")
    scenario = BY_NAME["start-0.2rad"].scenario(robot)
    hold = BY_NAME["hold-middle"].scenario(robot)
    assert np.allclose(np.abs(scenario.q0 - hold.q0), 0.2, rtol=0, atol=1e-12) and scenario.soft_start_s > 0
    short = replace(scenario, duration=0.01)
    soft = run(robot, "computed-torque", short, plant="pinocchio").record.signals
    hard = run(robot, "computed-torque", replace(short, soft_start_s=0.0), plant="pinocchio").record.signals
    at_rest = run(robot, "computed-torque", replace(short, trajectory=SimpleNamespace(
        evaluate=lambda t: (np.tile(scenario.q0, (len(t), 1)), np.zeros((len(t), 6)), np.zeros((len(t), 6))))),
        plant="pinocchio").record.signals
    assert np.allclose(soft["tau"][0], at_rest["tau"][0], rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(hard["tau"][0] - at_rest["tau"][0])) > 10.0  # N·m: the step the soft start removes
