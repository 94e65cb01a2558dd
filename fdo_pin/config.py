"""What the user configures, validated once at the edge: ``--config FILE.toml``.

A config has up to four tables: ``[controller]`` gain overrides (a key applies to every controller
that has that parameter; ``[controller.<name>]`` to one, see :mod:`fdo_pin.control.gains`),
``[scenario]`` settings (:data:`SCENARIO_OVERRIDES`), and ``[operating_range]``, the range the
default gains are sized over (:mod:`fdo_pin.control.design`), and ``[hardware]``, the drive
(:mod:`fdo_pin.model.hardware`; its keys win over the sidecar's).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from .control.controllers.base import MAX_CONTROL_PERIOD_S, MIN_CONTROL_PERIOD_S
from .control.design import OperatingRange, operating_range
from .errors import FdoPinError, FdoPinWarning
from .model.hardware import Hardware, parse_hardware, with_keys
from .model.robot import Robot
from .sim.drive import resolve
from .sim.plant import integration
from .sim.scenarios import Scenario
from .sim.sensors import Quantization, SensorNoise
from .tomlfile import read_tables

CONFIG_SECTIONS = ("controller", "scenario", "operating_range", "hardware")


@dataclass(frozen=True)
class RunConfig:
    """A ``--config FILE.toml``: gain overrides, scenario settings and the operating range the
    default gains are sized over (each validated when applied)."""

    path: Path | None = None
    controller: Mapping = field(default_factory=dict)
    scenario: Mapping = field(default_factory=dict)
    operating_range: Mapping = field(default_factory=dict)
    hardware: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        parse_hardware(self.hardware, self.path or "config")  # refused at load, before any work

    def hardware_for(self, robot: Robot) -> Hardware:
        """The drive of ``robot``: its sidecar's ``[hardware]`` with this config's keys over it."""
        return with_keys(robot.hardware, self.hardware, self.path or "config")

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


MIN_DT_S, MAX_DT_S = MIN_CONTROL_PERIOD_S, MAX_CONTROL_PERIOD_S  # 1 µs (log stamps are integer ns) to 1 s
# A run's arrays in memory, per sample and joint (float64s): the recorded signals, the reference, the
# plant's trace and the temporaries, measured with tracemalloc (paper_2dof and ur5, native and
# pinocchio plants, fdo-ntsmc and pd: 21 to 27).
RECORD_FLOATS_PER_JOINT = 27
# RK4 substeps in one run; measured here per substep: native plant 0.7 µs (paper arm) to 5 µs (z1), so
# 2 to 14 h; the Python plant 36 to 230 µs, days
MAX_PLANT_SUBSTEPS = 10**10

SCENARIO_OVERRIDES = {
    "duration": "s, > 0",
    "dt": f"control period s, {MIN_DT_S:g} to {MAX_DT_S:g}",
    "seed": "integer: the sensor noise's (not for the random scenario: sim --seed, sweep --first-seed)",
    "substeps": "plant substeps per control period, ≥ 1 (fixed: none added where a joint reverses)",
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
    if numbers.get("dt", MIN_DT_S) < MIN_DT_S:
        raise FdoPinError(source, f"scenario dt = {numbers['dt']:g} s is below {MIN_DT_S:g} s (log stamps are integer "
                                  "ns; no arm's control loop runs faster than 1 MHz)")
    if numbers.get("dt", MAX_DT_S) > MAX_DT_S:
        raise FdoPinError(source, f"scenario dt = {numbers['dt']:g} s is above {MAX_DT_S:g} s (no arm's control loop "
                                  "runs slower than 1 Hz)")
    for key in ("position_noise_std", "velocity_noise_std", "encoder_resolution"):
        if numbers.get(key, 0.0) < 0:
            raise FdoPinError(source, f"scenario {key} must be non-negative, got {numbers[key]:g}")
    if "seed" in numbers and scenario.name == "random":  # it would be logged, not drawn: refused, never ignored
        raise FdoPinError(source, "scenario seed does not apply to the random scenario, whose seed draws the whole "
                                  "run: give it as sim --seed N (sweep: --first-seed S)")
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


def available_memory_bytes() -> int | None:
    """Memory the system can give this process now (Linux ``MemAvailable``), or ``None`` if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def check_run_size(robot: Robot, scenario: Scenario, source: object, friction_scheme: str = "auto") -> None:
    """Refuse, in one line and before anything is allocated, a run that cannot fit in memory (its
    record: samples × :data:`RECORD_FLOATS_PER_JOINT` × joints float64s, against the memory
    available now) or in time (samples × substeps over :data:`MAX_PLANT_SUBSTEPS`, with the friction
    scheme the plant will run: :func:`fdo_pin.sim.simulate.plant_friction_scheme`)."""
    samples = scenario.duration / scenario.dt + 1  # a float: no overflow however absurd the duration
    record_bytes = samples * RECORD_FLOATS_PER_JOINT * robot.dof * 8
    available = available_memory_bytes()
    if available is not None and record_bytes > available:
        raise FdoPinError(source, f"{scenario.duration:g} s at dt = {scenario.dt:g} s is {_count(samples)} samples, whose "
                                  f"record needs about {record_bytes / 2**30:.3g} GiB of memory; "
                                  f"{available / 2**30:.3g} GiB are available")
    # at q0 only (the reference is not evaluated: that would allocate the run): a lower bound; the drive
    # resolved for one sample (its springs set substeps; the run's own resolve gives any note)
    true_robot = scenario.mismatch.apply(robot)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FdoPinWarning)
        drive = resolve(scenario.hardware, true_robot, scenario.dt, 1, scenario.seed)
    substeps = integration(true_robot, scenario.friction, scenario.q0[None, :], scenario.dt,
                           friction_scheme, scenario.substeps, drive)[1]
    if samples * substeps > MAX_PLANT_SUBSTEPS:
        raise FdoPinError(source, f"{_count(samples)} samples × {_count(substeps)} substeps = {samples * substeps:.4g} plant "
                                  f"substeps, more than the {MAX_PLANT_SUBSTEPS:.0e} fdo-pin runs (hours to days of wall time)")


def _count(number: float) -> str:
    """A count for a message: ``10,001`` up to 1e12, ``1e+300`` beyond."""
    return f"{number:,.0f}" if number < 1e12 else f"{number:.3g}"
