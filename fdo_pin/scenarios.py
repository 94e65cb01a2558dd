"""Scenarios: the reference, the initial state, the true plant and its disturbances, the metrics window.

* ``paper``: Section 6 (equations.md §5): q_d = sin(0.2πt) on every joint, q(0) = q_d(0) + 0.1 rad,
  friction (the robot's sidecar values), the 0/5 N·m square wave of period 4 s from t = 1 s, 10 s at
  1 kHz, RMS over 641 samples in [2, 10] s. On another arm the sine is centred in each joint's range
  with amplitude min(1 rad, 40 % of the half-range); disturbances are capped per joint (see _capped).
* ``paper-mismatch``: ``paper`` with the true last-link mass 1.2 × nominal (the paper's config B).
* ``stress``: a quintic out and back spanning 1 rad on every joint in 5 s, a 20 % payload mismatch
  (the true last link, which carries the load, is 1.2 × its nominal mass and inertia, as the paper's
  config B does with m2), friction of at least 1 % / 2 % of the effort limit, and the 5 N·m step
  for 0.5 s from t = 3 s.
* ``hold``: hold the middle of the range for 5 s under friction and the 5 N·m step at t = 2 s.
* ``section7``: the Section 7 experiment: quintic segments between seeded waypoints, the 5 N·m step
  for 0.5 s at t = 40 s, 80 s at the paper's 3 ms feedback period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from .disturbances import Friction, Quantization, SensorNoise, SquareWave, Step
from .errors import FdoPinError
from .plant import Mismatch
from .robot import Robot
from .trajectories import Hold, QuinticSegments, Sinusoid

SCENARIOS = ("paper", "paper-mismatch", "stress", "hold", "section7")
STEP_AMPLITUDE_NM = 5.0
DISTURBANCE_EFFORT_FRACTION = 0.5  # a disturbance never exceeds half a joint's effort limit ...
DISTURBANCE_ACCELERATION_RAD_S2 = 1000.0  # ... nor this acceleration of the joint it acts on
FRICTION_ACCELERATION_RAD_S2 = 100.0  # default Coulomb friction ≤ this acceleration (keeps RK4 non-stiff)


@dataclass(frozen=True)
class Scenario:
    """Everything about a run except the controller."""

    name: str
    trajectory: Sinusoid | QuinticSegments | Hold
    q0: np.ndarray  # rad
    v0: np.ndarray  # rad/s
    duration: float  # s
    dt: float  # control period, s
    mismatch: Mismatch = Mismatch()
    friction: Friction | None = None
    external: tuple[SquareWave | Step, ...] = ()
    noise: SensorNoise | None = None
    quantization: Quantization | None = None
    rms_start: float = 1.0  # s
    rms_samples: int | None = None  # None: every control sample from rms_start
    substeps: int | None = None  # None: automatic (plant.integration)
    seed: int = 0
    notes: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Control periods in the run; samples are taken at k·dt for k = 0..steps."""
        return int(round(self.duration / self.dt))

    def edges(self) -> list[float]:
        """Times (s) at which an external disturbance switches."""
        return sorted(e for d in self.external for e in d.edges(self.duration))

    def describe(self) -> dict:
        """Plain-data description for JSON output and logs."""
        return {
            "name": self.name, "duration": self.duration, "dt": self.dt, "seed": self.seed,
            "trajectory": type(self.trajectory).__name__,
            "q0": self.q0.tolist(), "v0": self.v0.tolist(),
            "mismatch": vars(self.mismatch),
            "friction": None if self.friction is None else
            {"viscous": self.friction.viscous.tolist(), "coulomb": self.friction.coulomb.tolist(),
             "smoothing_velocity": self.friction.smoothing_velocity},
            "external": [{"kind": type(d).__name__, **{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                                        for k, v in vars(d).items()}} for d in self.external],
            "noise": None if self.noise is None else vars(self.noise),
            "quantization": None if self.quantization is None else vars(self.quantization),
            "rms_start": self.rms_start, "rms_samples": self.rms_samples, "substeps": self.substeps,
            "edges": self.edges(), **self.notes,
        }


def _ranges(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Middle and half-range of each joint (±π for unbounded joints)."""
    low = np.where(np.isfinite(robot.position_lower), robot.position_lower, -math.pi)
    high = np.where(np.isfinite(robot.position_upper), robot.position_upper, math.pi)
    return 0.5 * (low + high), 0.5 * (high - low)


def _inertia(robot: Robot, q: np.ndarray) -> np.ndarray:
    """``1 / (M0⁻¹)_ii``: the inertia joint i's own torque sees (≤ M0_ii when joints couple)."""
    mass_matrix = pin.crba(robot.model, robot.model.createData(), robot.pinocchio_q(q))
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    return 1.0 / np.diag(np.linalg.inv(mass_matrix))


def _capped(robot: Robot, amplitude_nm: float, q: np.ndarray) -> np.ndarray:
    """``amplitude_nm`` per joint, capped by half the effort limit and 1000 rad/s² × 1/(M0⁻¹)_ii(q).

    A bare UR10 wrist (3·10⁻⁴ kg·m², no armature in its URDF) would otherwise see 16,000 rad/s².
    """
    return np.minimum.reduce([
        np.full(robot.dof, amplitude_nm),
        DISTURBANCE_EFFORT_FRACTION * robot.effort_limit,
        DISTURBANCE_ACCELERATION_RAD_S2 * _inertia(robot, q),
    ])


def _friction(robot: Robot, at_least_default: bool, q: np.ndarray) -> Friction | None:
    """The robot's friction; with ``at_least_default``, no less than 1 % (viscous, per rad/s) and
    2 % (Coulomb) of each joint's effort limit (50 N·m where none is given), the Coulomb part
    capped at 100 rad/s² × 1/(M0⁻¹)_ii(q) where the robot declares none."""
    viscous, coulomb = robot.viscous_friction.copy(), robot.coulomb_friction.copy()
    if at_least_default:
        effort = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, 50.0)
        default_coulomb = np.minimum(0.02 * effort, FRICTION_ACCELERATION_RAD_S2 * _inertia(robot, q))
        viscous, coulomb = np.maximum(viscous, 0.01 * effort), np.maximum(coulomb, default_coulomb)
    return Friction(viscous, coulomb) if np.any(viscous > 0) or np.any(coulomb > 0) else None


def make_scenario(robot: Robot, name: str) -> Scenario:
    """Build scenario ``name`` for ``robot`` (see the module docstring)."""
    n = robot.dof
    middle, half_range = _ranges(robot)
    if name in ("paper", "paper-mismatch"):
        paper_arm = robot.name == "paper_2dof"
        offset = np.zeros(n) if paper_arm else middle
        amplitude = np.ones(n) if paper_arm else np.minimum(1.0, 0.4 * half_range)
        trajectory = Sinusoid(offset, amplitude, 0.2 * math.pi)
        wave = SquareWave(_capped(robot, STEP_AMPLITUDE_NM, offset), period=4.0, duty=0.5, start=1.0)
        mismatch = Mismatch(last_link_mass_scale=1.2) if name == "paper-mismatch" else Mismatch()
        return Scenario(name, trajectory, offset + 0.1, np.zeros(n), 10.0, 1e-3, mismatch=mismatch,
                        friction=_friction(robot, False, offset), external=(wave,), rms_start=2.0, rms_samples=641)
    if name == "stress":
        span = np.minimum(1.0, 1.6 * half_range)  # 1 rad, or 80 % of a narrower joint's range
        start = middle - 0.5 * span
        waypoints = np.stack([start, start + span, start])
        trajectory = QuinticSegments(waypoints, np.array([0.0, 2.5, 5.0]))
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, start), start=3.0, duration=0.5)
        return Scenario(name, trajectory, start.copy(), np.zeros(n), 5.0, 1e-3, mismatch=Mismatch(last_link_mass_scale=1.2),
                        friction=_friction(robot, True, start), external=(step,))
    if name == "hold":
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, middle), start=2.0, duration=0.5)
        return Scenario(name, Hold(middle.copy()), middle.copy(), np.zeros(n), 5.0, 1e-3,
                        friction=_friction(robot, True, middle), external=(step,))
    if name == "section7":
        rng = np.random.default_rng(7)
        times = np.arange(0.0, 81.0, 10.0)
        waypoints = middle + rng.uniform(-0.5, 0.5, (times.size, n)) * np.minimum(1.0, half_range)
        waypoints[0] = 0.0
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, waypoints[0]), start=40.0, duration=0.5)
        return Scenario(name, QuinticSegments(waypoints, times), np.zeros(n), np.zeros(n), 80.0, 3e-3,
                        friction=_friction(robot, True, waypoints[0]), external=(step,), rms_start=1.0)
    raise FdoPinError(name, f"unknown scenario; choose from {', '.join(SCENARIOS)}")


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
