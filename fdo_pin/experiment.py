"""One run, assembled: robot + controller + gains + scenario -> closed loop -> summary.

Gains come from, in order: the controller's defaults for this robot (sized from the robot over its
operating range and the control period, :mod:`fdo_pin.design`), the sidecar's ``[controller]``
table (shared keys, then ``[controller.<name>]``), then the user's config. All are validated here,
once.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .controllers import REGISTRY, Controller, build_controller, parameter_catalog
from .controllers.base import COMMON_PARAMETERS
from .design import OperatingRange, design_point, operating_range
from .errors import FdoPinError
from .metrics import summarize
from .robot import Robot
from .scenarios import Scenario
from .simulate import MemorySink, Sink, StepFunction, simulate


if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

CONFIG_SECTIONS = ("controller", "scenario", "operating_range")


@dataclass(frozen=True)
class RunConfig:
    """A ``--config FILE.toml``: gain overrides, scenario settings and the operating range the
    default gains are sized over (each validated when applied)."""

    path: Path | None = None
    controller: Mapping = field(default_factory=dict)
    scenario: Mapping = field(default_factory=dict)
    operating_range: Mapping = field(default_factory=dict)

    def range_for(self, robot: Robot) -> OperatingRange:
        """The operating range for ``robot``: its full range, narrowed by ``[operating_range]``."""
        return operating_range(robot, self.operating_range, self.path or "config")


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
    return RunConfig(path, *(document.get(section, {}) for section in CONFIG_SECTIONS))


def _apply(values: dict, table: Mapping, controller: Controller, source: object) -> None:
    """Shared keys apply where the controller has them; ``[<controller name>]`` sub-tables must match."""
    known = {p.name for p in controller.layout.parameters}
    everything = set(parameter_catalog(controller.dof)) | {p.name for p in COMMON_PARAMETERS}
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
    robot: Robot, controller: Controller, control_period: float, overrides: Mapping | None = None,
    source: object = "config", where: OperatingRange | None = None,
) -> dict[str, np.ndarray]:
    """Defaults for ``robot`` at ``control_period`` (s) over ``where`` (default: the full range),
    then the sidecar's ``[controller]``, then ``overrides``; validated."""
    for table, origin in ((robot.controller_defaults, robot.sidecar_path), (overrides or {}, source)):
        if "control_period" in table:
            raise FdoPinError(origin, "set the control period with the scenario's dt, not control_period")
    values: dict = dict(controller.default_values(design_point(robot, control_period, where)))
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
