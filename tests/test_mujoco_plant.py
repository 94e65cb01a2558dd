"""The MuJoCo plant against the native one (both explicit RK4, same substeps)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the mujoco plant needs the optional mujoco package ([mujoco] extra)")

from conftest import PAPER_URDF, native_step, needs_c_compiler  # noqa: E402

from fdo_pin.control.controllers import build_controller  # noqa: E402
from fdo_pin.deploy.codegen import controller_prefix  # noqa: E402
from fdo_pin.experiment import run  # noqa: E402
from fdo_pin.model.robot import load_robot  # noqa: E402
from fdo_pin.sim.scenarios import make_scenario  # noqa: E402

pytestmark = needs_c_compiler


@pytest.mark.parametrize("target, scenario_name, duration", [(PAPER_URDF, "paper", 1.3), ("ur5", "stress", 1.2)])
def test_mujoco_and_native_agree_with_the_same_integrator(target, scenario_name, duration):
    robot = load_robot(target)
    scenario = replace(make_scenario(robot, scenario_name), duration=duration)
    native = run(robot, "fdo-ntsmc", scenario, plant="native", friction_scheme="explicit")
    built = build_controller(robot, "fdo-ntsmc", function_name=controller_prefix(robot, "fdo-ntsmc"))
    mujoco = run(robot, "fdo-ntsmc", scenario, plant="mujoco", step_function=native_step(robot, built))
    assert mujoco.record.info.substeps == native.record.info.substeps
    assert np.abs(mujoco.record.signals["q"] - native.record.signals["q"]).max() < 1e-12
    for key in ("max_abs_error_after_1s", "torque_hf_rms", "disturbance_estimation_rms"):
        assert np.allclose(mujoco.summary[key], native.summary[key], rtol=1e-7, atol=0), key


def test_mujoco_refuses_flexible_joints_in_one_line_before_the_run():
    from fdo_pin.control.controllers import build_controller
    from fdo_pin.control.gains import controller_values
    from fdo_pin.errors import FdoPinError
    from fdo_pin.model.hardware import parse_hardware
    from fdo_pin.sim.simulate import MemorySink, simulate

    robot = load_robot(PAPER_URDF)
    scenario = replace(make_scenario(robot, "paper"), duration=0.1,
                       hardware=parse_hardware({"joint_stiffness": 1e4}, "profile.toml"))
    controller = build_controller(robot, "pd")
    memory = MemorySink(scenario.steps + 1, robot.dof)
    with pytest.raises(FdoPinError) as refused:
        simulate(robot, controller, controller_values(robot, controller, scenario.dt), scenario, [memory], plant="mujoco")
    assert "[hardware] joint_stiffness" in str(refused.value) and "\n" not in str(refused.value)
    assert memory.signals == {} and memory.status == "running"  # no sink was begun
