"""What a config or a sidecar can do to the gains the arm gets, and what a run says of its outcome.

A ``[controller]`` table never sets the control period nor raises an effort limit; every gain has
a documented finite range; the specific ``[controller.<name>]`` table wins whatever the order; every
table is checked whichever controller runs; a bad API argument is refused naming it. A run's verdict
(held, missed, diverged) is judged against hand-computed errors, and ``sim`` exits 1 when it diverged.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import PAPER_URDF

from fdo_pin.cli import main
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.errors import FdoPinError
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.metrics import (
    DIVERGED_ERROR_RAD,
    run_verdict,
    summarize,
    tracking_tolerance,
)
from fdo_pin.sim.scenarios import make_scenario


def cli(capfd, *args) -> tuple[int, str, str]:
    status = main([str(arg) for arg in args])
    out, err = capfd.readouterr()
    return status, out, err


def assert_refused(capfd, args, message: str) -> None:
    status, out, err = cli(capfd, *args)
    assert (status, out) == (2, ""), err
    assert err.startswith("fdo-pin: ") and err.count("\n") == 1 and message in err, err


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


@pytest.fixture(scope="module")
def ur5_fdo(ur5):
    return build_controller(ur5, "fdo-ntsmc")


def config_file(tmp_path, text: str):
    path = tmp_path / "gains.toml"
    path.write_text(text)
    return path


COMMANDS = {  # each command that takes --config [controller] gains, on UR5
    "sim": lambda out: ["sim", "ur5", "--duration", "0.01", "--no-log"],
    "check": lambda out: ["check", "ur5", "--task", "hold-middle"],
    "codegen": lambda out: ["codegen", "ur5", "-o", out],
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("table, message", [
    ("[controller.fdo-ntsmc]\ncontrol_period = 0.002\n",
     "[controller.fdo-ntsmc] control_period: set the control period with the scenario's dt, not control_period"),
    ("[controller]\ncontrol_period = 0.002\n", "[controller] control_period: set the control period"),
    ("[controller.fdo-ntsmc]\neffort_limit = 10000\n", "[controller.fdo-ntsmc] effort_limit = 10000 N·m is above "
     "the robot's [150, 150, 150, 28, 28, 28] N·m: it may only be lowered (0 < effort_limit ≤ the robot's, per joint)"),
    ("[controller.fdo-ntsmc]\neffort_limit = inf\n", "effort_limit = inf N·m is above the robot's"),
    ("[controller]\neffort_limit = [150, 150, 150, 28, 28, 29]\n", "effort_limit = [150, 150, 150, 28, 28, 29] N·m"),
    ("[controller.fdo-ntsmc]\neffort_limit = 1e308\n",
     "parameter 'effort_limit' is outside its range 0.001 ≤ effort_limit ≤ 1e+06 N·m or inf (none): got 1e+308"),
    ("[controller.fdo-ntsmc]\nk = 1e308\n", "[controller.fdo-ntsmc] parameter 'k' is outside its range 0 ≤ k ≤ 4e+12 "
     "1/s²: got 1e+308"),
    ("[controller]\nk = 99999999999999999999\n", "parameter 'k' is outside its range 0 ≤ k ≤ 4e+12 1/s²: got 1e+20"),
    ("[controller.pd]\nkpp = 1\n", "[controller.pd] unknown parameter(s) ['kpp']"),
    ("[controller.pd]\nkp = 1e300\n", "[controller.pd] parameter 'kp' is outside its range"),
    ("[controller.nope]\nk = 1\n", "[controller.nope]: unknown controller"),
    ("[controller]\nk = [[1.0, 2.0]]\n", "parameter 'k' must be a number or a flat list of numbers, got [[1.0, 2.0]]"),
    ("[controller]\nk = '5'\n", "parameter 'k' must be a number or a flat list of numbers, got '5'"),
])
def test_a_config_cannot_change_the_period_raise_a_limit_or_leave_a_range(capfd, tmp_path, command, table, message):
    out = tmp_path / "out"
    assert_refused(capfd, [*COMMANDS[command](out), "--config", config_file(tmp_path, table)], message)
    assert not out.exists()  # codegen: nothing written


def test_a_lowered_effort_limit_is_what_the_controller_gets(ur5, ur5_fdo):
    lowered = [100.0, 150.0, 10.0, 28.0, 5.0, 0.5]
    values = controller_values(ur5, ur5_fdo, 1e-3, {"fdo-ntsmc": {"effort_limit": lowered}}, "test")
    assert values["effort_limit"].tolist() == lowered
    assert values["control_period"].tolist() == [1e-3]  # the scenario's dt, whatever the tables


def test_a_sidecar_cannot_raise_its_own_effort_limit_through_its_controller_table(capfd, tmp_path):
    urdf = tmp_path / "paper_2dof.urdf"
    urdf.write_bytes(PAPER_URDF.read_bytes())
    text = PAPER_URDF.with_suffix(".toml").read_text()
    sidecar = urdf.with_suffix(".toml")
    sidecar.write_text(f"{text}\n[controller]\neffort_limit = 1e5\n")
    assert_refused(capfd, ["sim", urdf, "--duration", "0.01", "--no-log"],
                   f"{sidecar}: [controller] effort_limit = 100000 N·m is above the robot's [100, 100] N·m")


@pytest.mark.parametrize("text", [
    "[controller]\nepsilon = 50\n[controller.fdo-ntsmc]\nepsilon = 1\n",
    "[controller.fdo-ntsmc]\nepsilon = 1\n[controller]\nepsilon = 50\n",  # TOML puts the later key in [controller.x]
])
def test_the_specific_table_wins_whatever_the_order(ur5, ur5_fdo, tmp_path, text):
    import tomllib

    table = tomllib.loads(text)["controller"]
    assert controller_values(ur5, ur5_fdo, 1e-3, table, "test")["epsilon"].tolist() == [1.0] * 6
    reordered = dict(reversed(list(table.items())))  # the same keys, the other order
    assert controller_values(ur5, ur5_fdo, 1e-3, reordered, "test")["epsilon"].tolist() == [1.0] * 6
    pd = build_controller(ur5, "pd")  # a controller without epsilon ignores both
    assert "epsilon" not in controller_values(ur5, pd, 1e-3, table, "test")


def test_in_a_sidecar_the_specific_table_wins_and_the_config_wins_over_the_sidecar(tmp_path):
    urdf = tmp_path / "paper_2dof.urdf"
    urdf.write_bytes(PAPER_URDF.read_bytes())
    text = PAPER_URDF.with_suffix(".toml").read_text()
    assert "[controller" not in text  # the shipped sidecar holds no gains
    urdf.with_suffix(".toml").write_text(f"{text}\n[controller.fdo-ntsmc]\nepsilon = 1.0\n\n[controller]\nepsilon = 0.3\n")
    robot = load_robot(urdf)
    controller = build_controller(robot, "fdo-ntsmc")
    assert controller_values(robot, controller, 1e-3)["epsilon"].tolist() == [1.0, 1.0]  # sidecar: specific wins
    assert controller_values(robot, controller, 1e-3, {"epsilon": 7.0}, "c")["epsilon"].tolist() == [7.0, 7.0]
    assert controller_values(robot, build_controller(robot, "ntsmc"), 1e-3)["epsilon"].tolist() == [0.3, 0.3]


@pytest.mark.parametrize("call, source, problem", [
    (lambda r, c: c.check(None), "values", "must be a mapping of parameter name to numbers, got NoneType"),
    (lambda r, c: c.default_values(None), "design", "must be a DesignPoint"),
    (lambda r, c: c.initial_state(np.zeros(5), controller_values(r, c, 1e-3)), "v0", "must be 6 velocities"),
    (lambda r, c: c.initial_state(np.full(6, np.nan), controller_values(r, c, 1e-3)), "v0", "is not finite"),
    (lambda r, c: c.initial_state(np.zeros(6), {"k": 1.0}), "values", "parameter 'control_period' has no value"),
    (lambda r, c: controller_values(r, c, 0), "control_period", "outside its range 1e-06 ≤ control_period ≤ 1 s"),
    (lambda r, c: controller_values(r, c, float("nan")), "control_period", "is NaN"),
    (lambda r, c: controller_values(r, c, "1e-3"), "control_period", "must be a number"),
    (lambda r, c: controller_values(r, "fdo-ntsmc", 1e-3), "controller", "must be a Controller"),
    (lambda r, c: controller_values(r, build_controller(load_robot("paper_2dof"), "pd"), 1e-3), "controller",
     "pd is built for 2 joint(s); robot ur5 has 6"),
    (lambda r, c: controller_values(r, c, 1e-3, [("k", 1.0)]), "config", "[controller] must be a table of gains"),
    (lambda r, c: controller_values(r, c, 1e-3, where="all"), "where", "must be an OperatingRange"),
    (lambda r, c: run(r, "fdo-ntsmc", "nope"), "scenario", "must be a Scenario"),
    (lambda r, c: run(r, "nope", make_scenario(r, "hold")), "nope", "unknown controller"),
    (lambda r, c: run(r, "pd", make_scenario(r, "hold"), controller=c), "controller", "is fdo-ntsmc, not pd"),
    (lambda r, c: run(r, "fdo-ntsmc", make_scenario(r, "hold"), controller=c,
                      values=controller_values(r, c, 2e-3)), "values", "control period of 0.002 s"),
    (lambda r, c: run(r, "fdo-ntsmc", make_scenario(r, "hold"), controller=c,
                      values={**controller_values(r, c, 1e-3), "effort_limit": np.full(6, 1e3)}), "values",
     "above the robot's"),
])
def test_the_python_api_refuses_bad_arguments_naming_them(ur5, ur5_fdo, call, source, problem):
    with pytest.raises(FdoPinError) as caught:
        call(ur5, ur5_fdo)
    assert caught.value.source == source and problem in caught.value.problem, caught.value
    assert "\n" not in str(caught.value)


def _record(errors: np.ndarray, dt: float) -> tuple[np.ndarray, dict]:
    t = np.arange(errors.shape[0]) * dt
    reference = np.sin(t)[:, None] * np.ones(errors.shape[1])
    return t, {"q": reference + errors, "q_ref": reference}


def test_the_verdict_by_hand():
    dt = 2e-3  # tolerance 5 mrad × 2² = 20 mrad
    assert tracking_tolerance(dt) == pytest.approx(0.02)
    errors = np.zeros((1001, 2))  # 2 s
    errors[:500, 0] = 0.5  # a start transient: judged only from 1 s
    assert run_verdict(*_record(errors, dt), dt, ["a", "b"]) == {"verdict": "held", "tolerance": pytest.approx(0.02),
                                                                 "diverged": None}
    errors[700, 1] = -0.021  # 21 mrad after 1 s
    assert run_verdict(*_record(errors, dt), dt, ["a", "b"])["verdict"] == "missed"
    errors[450:, 1] = -1.5  # beyond 1 rad from t = 0.9 s on: diverged, named where it left
    errors[460:, 0] = 2.0
    assert run_verdict(*_record(errors, dt), dt, ["a", "b"]) == {
        "verdict": "diverged", "tolerance": pytest.approx(0.02), "diverged": {"joint": "b", "t": 0.9, "error": 1.5}}
    short = np.full((101, 1), DIVERGED_ERROR_RAD * 1.01)  # 0.2 s: the whole run is the window
    assert run_verdict(*_record(short, dt), dt, ["a"])["diverged"] == {"joint": "a", "t": 0.0, "error": 1.01}


def test_a_diverging_run_exits_1_naming_joint_and_time_and_its_figures_are_unchanged(capfd, tmp_path):
    """A PD with no gains lets the paper arm fall: its error leaves ±1 rad, first on joint 1."""
    config = config_file(tmp_path, "[controller.pd]\nkp = 0\nkd = 0\n")
    status, out, err = cli(capfd, "sim", "--controller", "pd", "--duration", "2", "--config", config, "--no-log",
                           "--json")
    summary = json.loads(out)
    assert status == 1 and summary["verdict"] == "diverged"
    joint, t = summary["diverged"]["joint"], summary["diverged"]["t"]
    assert err == f"fdo-pin: run diverged: joint {joint}'s error left ±1 rad at t = {t:.4f} s\n"
    robot = load_robot("paper_2dof")
    scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=2.0)
    outcome = run(robot, "pd", scenario, {"pd": {"kp": 0, "kd": 0}}, plant="pinocchio")
    record = outcome.record
    error = np.abs(record.signals["q"] - record.signals["q_ref"])
    first = int(np.argmax(np.any(error > 1.0, axis=1)))  # never back within 1 rad here
    assert np.all(np.any(error[first:] > 1.0, axis=1))
    assert (joint, t) == (robot.joint_names[int(np.argmax(error[first]))], pytest.approx(record.t[first], abs=2e-3))
    figures = summarize(record.t, record.signals, dt=scenario.dt, duration=scenario.duration, edges=scenario.edges(),
                        rms_start=scenario.rms_start, rms_samples=scenario.rms_samples,
                        effort_limit=robot.effort_limit)
    assert all(outcome.summary[key] == value for key, value in figures.items())  # the verdict changed no figure


def test_a_run_that_holds_says_held_and_exits_0(capfd):
    status, out, err = cli(capfd, "sim", "--duration", "1.5", "--no-log", "--json")
    summary = json.loads(out)
    assert (status, err) == (0, "")
    assert summary["verdict"] == "held" and summary["diverged"] is None and summary["tolerance"] == 5e-3
    assert max(summary["max_abs_error_after_1s"]) <= summary["tolerance"]
