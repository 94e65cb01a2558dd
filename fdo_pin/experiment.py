"""One run, assembled: robot + controller + gains (:mod:`fdo_pin.control.gains`) + scenario -> closed loop
-> summary (from the record, as a log would give it)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from . import __version__
from .control.controllers import Controller, controller_spec
from .control.design import OperatingRange
from .control.gains import require_controller_for
from .errors import FdoPinError
from .model.robot import Robot, require_robot
from .sim.metrics import run_verdict, summarize
from .sim.runspec import ResolvedRun, RunSpec, resolve_run
from .sim.scenarios import Scenario
from .sim.simulate import (
    MemorySink,
    Progress,
    Sink,
    StepFunction,
    choose_plant,
    simulate,
)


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
    plant: str | None = None,
    friction_scheme: str = "auto",
    progress: Progress | None = None,
    values: dict | None = None,
) -> RunOutcome:
    """Simulate one controller on one scenario and summarize it from the record.

    The run's spec (:class:`fdo_pin.sim.runspec.RunSpec`) is ``robot``, ``controller_name``,
    ``overrides`` (named ``source`` in a refusal), ``where`` (the operating range the default gains
    are sized over, :mod:`fdo_pin.control.design`), the scenario's drive, ``plant``, ``backend`` and
    ``rule_base``; it is resolved (:func:`fdo_pin.sim.runspec.resolve_run`) and run on ``scenario``
    (:func:`run_resolved`; ``friction_scheme`` and ``progress`` go to
    :func:`fdo_pin.sim.simulate.simulate`). ``plant=None`` is ``native`` where a C compiler exists
    (else ``pinocchio``), or ``pinocchio`` when a ``step_function`` is given (the native loop runs
    its own compiled step). ``step_function`` is a step for the Python plants, reported as
    ``backend``; without one, ``backend`` (``casadi``, ``compiled`` or ``auto``) chooses it.
    ``controller`` is one already built (its C symbol prefix for the native plant), ``values``
    gains already checked by :func:`fdo_pin.control.gains.controller_values` for it and the period
    (a caller that must refuse bad gains before it creates anything). A bad argument is refused
    naming it, before anything runs.
    """
    require_robot(robot)
    controller_spec(controller_name)
    if not isinstance(scenario, Scenario):
        raise FdoPinError("scenario", f"must be a Scenario (see fdo_pin.sim.scenarios.make_scenario), got "
                                      f"{type(scenario).__name__} {scenario!r:.40}")
    if controller is not None and require_controller_for(robot, controller).name != controller_name:
        raise FdoPinError("controller", f"is {controller.name}, not {controller_name}")
    if plant is None:
        plant = "pinocchio" if step_function is not None else choose_plant("native")[0]
    spec = RunSpec(robot, controller_name, {} if overrides is None else overrides, source, where, scenario.hardware,
                   plant, "casadi" if step_function is not None else backend, rule_base)
    resolved = resolve_run(spec, scenario.dt, controller, values)
    return run_resolved(resolved, scenario, sinks, friction_scheme, progress,
                        None if step_function is None else (step_function, backend))


def run_resolved(resolved: ResolvedRun, scenario: Scenario, sinks: list[Sink] = (), friction_scheme: str = "auto",
                 progress: Progress | None = None,
                 step: tuple[StepFunction, str] | None = None) -> RunOutcome:
    """Simulate a resolved run (:func:`fdo_pin.sim.runspec.resolve_run`) on ``scenario`` (at its
    control period, on its spec's drive) and summarize it from the record; ``step`` is a
    ``(step function, backend)`` for the Python plants in place of the resolved one."""
    if scenario.dt != resolved.control_period:  # the gains were designed and checked for that period
        raise FdoPinError("scenario", f"runs at dt = {scenario.dt:g} s, but its run was resolved for "
                                      f"{resolved.control_period:g} s")
    function, backend, _ = resolved.step if step is None else (*step, None)
    memory = MemorySink(scenario.steps + 1, resolved.robot.dof)
    wall = simulate(resolved.robot, resolved.controller, resolved.values, scenario, [memory, *sinks], function,
                    backend, resolved.spec.plant, friction_scheme, progress)
    summary = run_summary(resolved.robot, resolved.controller, resolved.values, scenario, memory)
    return RunOutcome(summary, memory, wall)


def run_summary(robot: Robot, controller: Controller, values, scenario: Scenario, record: MemorySink) -> dict:
    """The `sim --json` object of a finished run: its figures, then its verdict
    (:func:`fdo_pin.sim.metrics.run_verdict`), which changes none of them."""
    figures = summarize(
        record.t, record.signals, dt=scenario.dt, duration=scenario.duration, edges=scenario.edges(),
        rms_start=scenario.rms_start, rms_samples=scenario.rms_samples, effort_limit=robot.effort_limit,
    )
    return {
        "robot": robot.name,
        "controller": controller.name,
        "scenario": scenario.name,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "joints": list(robot.joint_names),
        **figures,
        **run_verdict(record.t, record.signals, scenario.dt, robot.joint_names),
        "parameters": controller.layout.unpack(controller.layout.pack(values)),
        "diagnostics": [dataclasses.asdict(signal) for signal in controller.diagnostics],
        "fdo_pin_version": __version__,
        "log": None,
    }
