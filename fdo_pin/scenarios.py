"""Scenarios: the reference, the initial state, the true plant and its disturbances, the metrics window.

* ``paper``: Section 6 (equations.md §5): q_d = sin(0.2πt) on every joint, q(0) = q_d(0) + 0.1 rad,
  friction (the robot's sidecar values), the 0/5 N·m square wave of period 4 s from t = 1 s, 10 s at
  1 kHz, RMS over 641 samples in [2, 10] s. The sine is centred in each joint's range with amplitude
  min(1 rad, 40 % of the half-range), which is the paper's sin(0.2πt) on its ±π arm; disturbances
  are capped per joint (see _capped).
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
from dataclasses import dataclass, field

import numpy as np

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
    low, high = robot.position_range()
    return 0.5 * (low + high), 0.5 * (high - low)


def _inertia(robot: Robot, q: np.ndarray) -> np.ndarray:
    """``1 / (M0⁻¹)_ii``: the inertia joint i's own torque sees (≤ M0_ii when joints couple)."""
    return 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(q)))


def _capped(robot: Robot, amplitude_nm: float, path: np.ndarray) -> np.ndarray:
    """``amplitude_nm`` per joint, so that no joint is accelerated by more than 1000 rad/s².

    Per joint: capped by half the effort limit and by 1000 rad/s² × 1/(M0⁻¹)_ii (a bare UR10 wrist,
    3·10⁻⁴ kg·m², would otherwise see 16,000 rad/s²). Then the whole vector d is scaled down so that
    ``max_j |(M0⁻¹(q) d)_j| ≤ 1000 rad/s²`` at every configuration q of ``path`` (k × n): torques on
    the shoulder of a light arm accelerate its wrist through the off-diagonal terms of M0⁻¹ (on
    SO-100 the gripper saw 3400 rad/s² from its own cap alone).
    """
    amplitude = np.minimum.reduce([
        np.full(robot.dof, amplitude_nm),
        DISTURBANCE_EFFORT_FRACTION * robot.effort_limit,
        DISTURBANCE_ACCELERATION_RAD_S2 * _inertia(robot, path[0]),
    ])
    worst = max(np.max(np.abs(np.linalg.solve(robot.mass_matrix(q), amplitude))) for q in path)
    return amplitude * min(1.0, DISTURBANCE_ACCELERATION_RAD_S2 / worst)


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


def _path(trajectory, duration: float, samples: int = 21) -> np.ndarray:
    """Reference positions at ``samples`` evenly spaced times in [0, duration] (samples × n)."""
    return trajectory.evaluate(np.linspace(0.0, duration, samples))[0]


def require_scenario(name: str) -> str:
    """``name`` if it is a scenario; an unknown name is refused in one line."""
    if name not in SCENARIOS:
        raise FdoPinError(name, f"unknown scenario; choose from {', '.join(SCENARIOS)}")
    return name


def make_scenario(robot: Robot, name: str) -> Scenario:
    """Build scenario ``name`` for ``robot`` (see the module docstring)."""
    require_scenario(name)
    n = robot.dof
    middle, half_range = _ranges(robot)
    if name in ("paper", "paper-mismatch"):
        offset, amplitude = middle, np.minimum(1.0, 0.4 * half_range)  # the paper's arm: 0 and 1 rad
        trajectory = Sinusoid(offset, amplitude, 0.2 * math.pi)
        wave = SquareWave(_capped(robot, STEP_AMPLITUDE_NM, _path(trajectory, 10.0)), period=4.0, duty=0.5, start=1.0)
        mismatch = Mismatch(last_link_mass_scale=1.2) if name == "paper-mismatch" else Mismatch()
        return Scenario(name, trajectory, offset + 0.1, np.zeros(n), 10.0, 1e-3, mismatch=mismatch,
                        friction=_friction(robot, False, offset), external=(wave,), rms_start=2.0, rms_samples=641)
    if name == "stress":
        span = np.minimum(1.0, 1.6 * half_range)  # 1 rad, or 80 % of a narrower joint's range
        start = middle - 0.5 * span
        waypoints = np.stack([start, start + span, start])
        trajectory = QuinticSegments(waypoints, np.array([0.0, 2.5, 5.0]))
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, _path(trajectory, 5.0)), start=3.0, duration=0.5)
        return Scenario(name, trajectory, start.copy(), np.zeros(n), 5.0, 1e-3, mismatch=Mismatch(last_link_mass_scale=1.2),
                        friction=_friction(robot, True, start), external=(step,))
    if name == "hold":
        return hold_scenario(robot, middle, name)
    if name == "section7":
        rng = np.random.default_rng(7)
        times = np.arange(0.0, 81.0, 10.0)
        waypoints = middle + rng.uniform(-0.5, 0.5, (times.size, n)) * np.minimum(1.0, half_range)
        waypoints[0] = 0.0
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, waypoints), start=40.0, duration=0.5)
        return Scenario(name, QuinticSegments(waypoints, times), np.zeros(n), np.zeros(n), 80.0, 3e-3,
                        friction=_friction(robot, True, waypoints[0]), external=(step,), rms_start=1.0)
    raise AssertionError(name)  # require_scenario admitted a name with no branch above


def hold_scenario(robot: Robot, position: np.ndarray, name: str) -> Scenario:
    """Hold ``position`` (rad) for 5 s under the default friction and the 5 N·m step at t = 2 s."""
    step = Step(_capped(robot, STEP_AMPLITUDE_NM, position[None, :]), start=2.0, duration=0.5)
    return Scenario(name, Hold(position.copy()), position.copy(), np.zeros(robot.dof), 5.0, 1e-3,
                    friction=_friction(robot, True, position), external=(step,))


def point_to_point_scenario(robot: Robot, speed_max: np.ndarray, acceleration_max: np.ndarray,
                            name: str) -> Scenario:
    """A fast rest-to-rest quintic out and back over the stress span, as fast as ``speed_max`` and
    ``acceleration_max`` allow (rad/s, rad/s² per joint), held 1 s before, 0.5 s between, 1 s after.

    A quintic over Δ in T peaks at 1.875 Δ/T in speed and 5.77 Δ/T² in acceleration, so
    ``T = max_i max(1.875 Δ_i / v_i, (5.77 Δ_i / a_i)^½)``.
    """
    middle, half_range = _ranges(robot)
    span = np.minimum(1.0, 1.6 * half_range)
    start = middle - 0.5 * span
    duration_s = float(np.max(np.maximum(1.875 * span / speed_max, np.sqrt(5.77 * span / acceleration_max))))
    times = np.array([0.0, 1.0, 1.0 + duration_s, 1.5 + duration_s, 1.5 + 2 * duration_s])
    trajectory = QuinticSegments(np.stack([start, start, start + span, start + span, start]), times)
    return Scenario(name, trajectory, start.copy(), np.zeros(robot.dof), float(times[-1]) + 1.0, 1e-3,
                    friction=_friction(robot, True, start), notes={"move_duration_s": duration_s})
