"""What the user configures, validated once at the edge: ``--config FILE.toml``.

A config has up to three tables: ``[controller]`` gain overrides (a key applies to every controller
that has that parameter; ``[controller.<name>]`` to one, see :mod:`fdo_pin.gains`),
``[scenario]`` settings (:data:`SCENARIO_OVERRIDES`), and ``[operating_range]``, the range the
default gains are sized over (:mod:`fdo_pin.design`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from .design import OperatingRange, operating_range
from .sensors import Quantization, SensorNoise
from .errors import FdoPinError
from .robot import Robot
from .scenarios import Scenario
from .tomlfile import read_tables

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
    """Parse ``path``; ``None`` gives an empty config. A missing or unreadable file is refused."""
    if path is None:
        return RunConfig()
    if not path.exists():
        raise FdoPinError(path, "no such config file")
    document = read_tables(path, CONFIG_SECTIONS)
    return RunConfig(path, *(document.get(section, {}) for section in CONFIG_SECTIONS))


SCENARIO_OVERRIDES = {
    "duration": "s, > 0",
    "dt": "control period s, > 0",
    "seed": "integer",
    "substeps": "RK4 substeps per control period, ≥ 1",
    "position_noise_std": "rad, ≥ 0",
    "velocity_noise_std": "rad/s, ≥ 0",
    "encoder_resolution": "rad, ≥ 0 (0 = none)",
}


def override_scenario(scenario: Scenario, values: dict, source: object) -> Scenario:
    """Apply validated ``[scenario]`` overrides (CLI/TOML edge)."""
    unknown = sorted(set(values) - set(SCENARIO_OVERRIDES))
    if unknown:
        raise FdoPinError(source, f"unknown scenario setting(s) {unknown}; known: {sorted(SCENARIO_OVERRIDES)}")
    numbers = {}
    for key, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise FdoPinError(source, f"scenario {key} must be a finite number, got {value!r}")
        numbers[key] = float(value)
    for key in ("duration", "dt"):
        if key in numbers and numbers[key] <= 0:
            raise FdoPinError(source, f"scenario {key} must be positive, got {numbers[key]:g}")
    for key in ("position_noise_std", "velocity_noise_std", "encoder_resolution"):
        if numbers.get(key, 0.0) < 0:
            raise FdoPinError(source, f"scenario {key} must be non-negative, got {numbers[key]:g}")
    if "seed" in numbers and numbers["seed"] != int(numbers["seed"]):
        raise FdoPinError(source, f"scenario seed must be an integer, got {values['seed']!r}")
    if "substeps" in numbers and (numbers["substeps"] < 1 or numbers["substeps"] != int(numbers["substeps"])):
        raise FdoPinError(source, f"scenario substeps must be a positive integer, got {values['substeps']!r}")
    changes: dict = {}
    if "duration" in numbers:
        changes["duration"] = numbers["duration"]
    if "dt" in numbers:
        changes["dt"] = numbers["dt"]
    if "seed" in numbers:
        changes["seed"] = int(numbers["seed"])
    if "substeps" in numbers:
        changes["substeps"] = int(numbers["substeps"])
    if numbers.get("position_noise_std", 0) > 0 or numbers.get("velocity_noise_std", 0) > 0:
        changes["noise"] = SensorNoise(numbers.get("position_noise_std", 0.0), numbers.get("velocity_noise_std", 0.0),
                                       int(numbers.get("seed", scenario.seed)))
    if numbers.get("encoder_resolution", 0) > 0:
        changes["quantization"] = Quantization(numbers["encoder_resolution"])
    updated = replace(scenario, **changes)
    if updated.dt > updated.duration:
        raise FdoPinError(source, f"scenario dt = {updated.dt:g} s exceeds the duration {updated.duration:g} s")
    return updated
