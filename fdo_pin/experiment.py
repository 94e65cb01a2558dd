"""One run, assembled: robot + controller + gains + scenario -> closed loop -> summary.

Gains come from, in order: the controller's defaults for this robot (torque-scaled, see
:class:`~fdo_pin.controllers.base.DesignPoint`), the sidecar's ``[controller]`` table (shared keys,
then ``[controller.<name>]``), then the user's config. All are validated here, once.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from . import __version__
from .codegen import controller_prefix
from .controllers import REGISTRY, Controller, DesignPoint, build_controller
from .controllers.base import COMMON_PARAMETERS
from .errors import FdoPinError
from .fuzzy import RuleBase
from .metrics import summarize
from .observers import FuzzyDisturbanceObserver, NonlinearDisturbanceObserver
from .robot import Robot
from .scenarios import Scenario
from .simulate import MemorySink, Progress, Sink, StepFunction, simulate


if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

CONFIG_SECTIONS = ("controller", "scenario")


@dataclass(frozen=True)
class RunConfig:
    """A ``--config FILE.toml``: gain overrides and scenario settings (validated when applied)."""

    path: Path | None = None
    controller: Mapping = field(default_factory=dict)
    scenario: Mapping = field(default_factory=dict)


def load_config(path: Path | None) -> RunConfig:
    """Parse ``path`` (``[controller]`` and ``[scenario]`` tables); ``None`` gives an empty config."""
    if path is None:
        return RunConfig()
    if not path.is_file():
        raise FdoPinError(path, "no such config file")
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise FdoPinError(path, f"not valid TOML ({error})") from None
    unknown = sorted(set(document) - set(CONFIG_SECTIONS))
    if unknown:
        raise FdoPinError(path, f"unknown section(s) {unknown}; expected {list(CONFIG_SECTIONS)}")
    for section in CONFIG_SECTIONS:
        if not isinstance(document.get(section, {}), dict):
            raise FdoPinError(path, f"[{section}] must be a table")
    return RunConfig(path, document.get("controller", {}), document.get("scenario", {}))


def design_point(robot: Robot, scenario: Scenario) -> DesignPoint:
    """Where default gains are sized: M0_ii at the reference's start, the reference's range."""
    times = np.arange(scenario.steps + 1) * scenario.dt
    q_ref, v_ref, _ = scenario.trajectory.evaluate(times)
    data = robot.model.createData()
    mass_matrix = pin.crba(robot.model, data, robot.pinocchio_q(q_ref[0]))
    return DesignPoint(
        dof=robot.dof,
        inertia_scale=np.diag(mass_matrix).copy(),
        effort_limit=robot.effort_limit.copy(),
        control_period=scenario.dt,
        position_low=q_ref.min(axis=0),
        position_high=q_ref.max(axis=0),
        speed_max=np.abs(v_ref).max(axis=0),
    )


def _all_parameter_names(dof: int) -> set[str]:
    names = {p.name for p in COMMON_PARAMETERS}
    for law, _, _ in REGISTRY.values():
        names |= {p.name for p in law.parameters(dof)}
    observers = (FuzzyDisturbanceObserver(RuleBase("per-joint", dof)), NonlinearDisturbanceObserver())
    for observer in observers:
        names |= {p.name for p in observer.parameters(dof)}
    return names


def _apply(values: dict, table: Mapping, controller: Controller, source: object) -> None:
    """Shared keys apply where the controller has them; ``[<controller name>]`` sub-tables must match."""
    known = {p.name for p in controller.layout.parameters}
    everything = _all_parameter_names(controller.dof)
    for key, value in table.items():
        if isinstance(value, Mapping):
            if key not in REGISTRY:
                raise FdoPinError(source, f"[controller.{key}]: unknown controller; choose from {', '.join(REGISTRY)}")
            if key == controller.name:
                unknown = sorted(set(value) - known)
                if unknown:
                    raise FdoPinError(source, f"[controller.{key}] unknown parameter(s) {unknown}; known: {sorted(known)}")
                values.update(value)
        elif key in known:
            values[key] = value
        elif key not in everything:
            raise FdoPinError(source, f"[controller] unknown parameter {key!r}")


def controller_values(
    robot: Robot, controller: Controller, scenario: Scenario, overrides: Mapping | None = None, source: object = "config"
) -> dict[str, np.ndarray]:
    """Defaults, then the sidecar's ``[controller]``, then ``overrides``; validated."""
    for table, where in ((robot.controller_defaults, robot.sidecar_path), (overrides or {}, source)):
        if "control_period" in table:
            raise FdoPinError(where, "set the control period with the scenario's dt, not control_period")
    values: dict = dict(controller.default_values(design_point(robot, scenario)))
    _apply(values, robot.controller_defaults, controller, robot.sidecar_path)
    _apply(values, overrides or {}, controller, source)
    checked_source = source if overrides else (robot.sidecar_path or robot.urdf_path)
    return controller.check(values, checked_source)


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
    plant: str = "pinocchio",
    friction_scheme: str = "auto",
    progress: Progress | None = None,
) -> RunOutcome:
    """Simulate one controller on one scenario and summarize it from the record.

    ``plant``, ``friction_scheme`` and ``progress`` go to :func:`fdo_pin.simulate.simulate`; for
    ``plant="native"`` the controller is built with its C symbol prefix (if not given).
    """
    if controller is None:
        prefix = controller_prefix(robot, controller_name) if plant == "native" else None
        controller = build_controller(robot, controller_name, rule_base, function_name=prefix)
    values = controller_values(robot, controller, scenario, overrides, source)
    memory = MemorySink(scenario.steps + 1, robot.dof)
    wall = simulate(robot, controller, values, scenario, [memory, *sinks], step_function, backend, plant,
                    friction_scheme, progress)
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
