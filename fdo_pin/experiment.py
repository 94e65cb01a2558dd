"""One run, assembled: robot + controller + gains (:mod:`fdo_pin.gains`) + scenario -> closed loop
-> summary (from the record, as a log would give it)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from . import __version__
from .controllers import Controller, build_controller
from .design import OperatingRange
from .gains import controller_values
from .metrics import summarize
from .robot import Robot
from .scenarios import Scenario
from .simulate import MemorySink, Sink, StepFunction, simulate


@dataclass
class RunOutcome:
    summary: dict  # the `sim --json` object
    record: MemorySink
    wall_time_s: float


def run(
    robot: Robot,
    controller_name: str,
    scenario: Scenario,
    overrides: Mapping | None = None,
    source: object = "config",
    sinks: list[Sink] = (),
    step_function: StepFunction | None = None,
    backend: str = "casadi",
    rule_base: str | None = None,
    controller: Controller | None = None,
    where: OperatingRange | None = None,
) -> RunOutcome:
    """Simulate one controller on one scenario and summarize it from the record."""
    controller = controller or build_controller(robot, controller_name, rule_base)
    values = controller_values(robot, controller, scenario.dt, overrides, source, where)
    memory = MemorySink(scenario.steps + 1, robot.dof)
    wall = simulate(robot, controller, values, scenario, [memory, *sinks], step_function, backend)
    summary = run_summary(robot, controller, values, scenario, memory)
    return RunOutcome(summary, memory, wall)


def run_summary(robot: Robot, controller: Controller, values, scenario: Scenario, record: MemorySink) -> dict:
    """The `sim --json` object of a finished run."""
    figures = summarize(
        record.t, record.signals, dt=scenario.dt, duration=scenario.duration, edges=scenario.edges(),
        rms_start=scenario.rms_start, rms_samples=scenario.rms_samples, effort_limit=robot.effort_limit,
        has_observer=controller.observer is not None,
    )
    return {
        "robot": robot.name,
        "controller": controller.name,
        "scenario": scenario.name,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "joints": list(robot.joint_names),
        **figures,
        "parameters": controller.layout.unpack(controller.layout.pack(values)),
        "fdo_pin_version": __version__,
        "log": None,
    }
