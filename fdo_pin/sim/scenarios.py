"""Scenarios: the reference, the initial state, the true plant and its disturbances, the metrics window.

* ``paper``: Section 6 (docs/method.md §8): q_d = sin(0.2πt) on every joint, q(0) = q_d(0) + 0.1 rad,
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
* ``section7``: the Section 7 experiment: quintic segments from the scenarios' centre (the paper's
  arm: 0) through seeded waypoints, each joint's motion shrunk towards the centre until the
  reference needs ≤ 70 % of every effort limit (as every scenario's), the 5 N·m step for 0.5 s at
  t = 40 s, 80 s at the paper's 3 ms feedback period.
* ``random``: one member of the Monte-Carlo family, drawn from an integer seed
  (:func:`random_scenario`): payload, friction, step disturbance, initial error, sensor noise and a
  quintic reference, each sized to the arm as the fixed scenarios are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..errors import FdoPinError
from ..model.disturbances import Friction, SquareWave, Step
from ..model.hardware import Hardware
from ..model.robot import Robot
from .plant import Mismatch
from .sensors import Quantization, SensorNoise
from .trajectories import Hold, QuinticSegments, Recorded, Sinusoid

SOFT_START_S = 0.5  # s: how long the soft start blends the reference from the measured state
SCENARIOS = ("paper", "paper-mismatch", "stress", "hold", "section7", "random")
STEP_AMPLITUDE_NM = 5.0
DISTURBANCE_EFFORT_FRACTION = 0.5  # a disturbance never exceeds half a joint's effort limit ...
DISTURBANCE_ACCELERATION_RAD_S2 = 1000.0  # ... nor this acceleration of the joint it acts on
FRICTION_ACCELERATION_RAD_S2 = 100.0  # default Coulomb friction ≤ this acceleration (keeps RK4 non-stiff)
CENTRE_LOAD_FRACTION = 0.5  # the scenarios leave the middle of the range if gravity there needs more
REFERENCE_LOAD_FRACTION = 0.7  # a reference never needs more of any effort limit than this


@dataclass(frozen=True)
class Scenario:
    """Everything about a run except the controller."""

    name: str
    trajectory: Sinusoid | QuinticSegments | Hold | Recorded
    q0: np.ndarray  # rad
    v0: np.ndarray  # rad/s
    duration: float  # s
    dt: float  # control period, s
    mismatch: Mismatch = Mismatch()
    friction: Friction | None = None
    external: tuple[SquareWave | Step, ...] = ()
    noise: SensorNoise | None = None
    quantization: Quantization | None = None
    hardware: Hardware = Hardware()  # the drive between controller and joints (ideal by default)
    soft_start_s: float = 0.0  # > 0: the reference starts at the initial state and blends onto the task's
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
            "hardware": self.hardware.table(), "soft_start_s": self.soft_start_s,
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


def _capped(robot: Robot, amplitude_nm: float, path: np.ndarray, required: np.ndarray) -> np.ndarray:
    """``amplitude_nm`` per joint, within what the actuator has left and so that no joint is
    accelerated by more than 1000 rad/s².

    Per joint: capped by half the torque the reference leaves (``½ (τ_max − max_t |τ_ref|)``, with
    ``required`` the reference's torques, :func:`required_torque`) and by 1000 rad/s² × 1/(M0⁻¹)_ii
    (a bare UR10 wrist, 3·10⁻⁴ kg·m², would otherwise see 16,000 rad/s²). Then the whole vector d is
    scaled down so that ``max_j |(M0⁻¹(q) d)_j| ≤ 1000 rad/s²`` at every configuration q of ``path``
    (k × n): torques on the shoulder of a light arm accelerate its wrist through the off-diagonal
    terms of M0⁻¹ (on SO-100 the gripper saw 3400 rad/s² from its own cap alone).
    """
    headroom = robot.effort_limit - np.max(required, axis=0)
    amplitude = np.minimum.reduce([
        np.full(robot.dof, amplitude_nm),
        np.maximum(DISTURBANCE_EFFORT_FRACTION * headroom, 0.0),
        DISTURBANCE_ACCELERATION_RAD_S2 * _inertia(robot, path[0]),
    ])
    worst = max(np.max(np.abs(np.linalg.solve(robot.mass_matrix(q), amplitude))) for q in path)
    return amplitude * min(1.0, DISTURBANCE_ACCELERATION_RAD_S2 / worst) if worst > 0 else amplitude


def required_torque(robot: Robot, trajectory, friction: Friction | None, duration: float,
                    samples: int = 41) -> np.ndarray:
    """How much torque the reference needs on the nominal model (samples × n, N·m, magnitudes):
    ``|M0 q̈_ref + C0 q̇_ref + G0 + η_v q̇_ref| + μ_c``, the Coulomb friction counted in full against
    it (a slow or resting joint still has to break away), at evenly spaced times."""
    data = robot.model.createData()
    q_ref, v_ref, a_ref = trajectory.evaluate(np.linspace(0.0, duration, samples))
    torques = np.array([pin.rnea(robot.model, data, robot.pinocchio_q(q), v, a) for q, v, a in zip(q_ref, v_ref, a_ref)])
    if friction is None:
        return np.abs(torques)
    return np.abs(torques + friction.viscous * v_ref) + friction.coulomb


def centre(robot: Robot) -> np.ndarray:
    """Where the scenarios run: the middle of each joint's range, unless holding it against gravity
    needs more than half of some effort limit (Talos's and Baxter's arms stretched out need 97 % and
    95 %); then the least gravity-loaded (``max_i |G_i|/τ_i``) of 256 seeded configurations."""
    middle, _ = _ranges(robot)
    data = robot.model.createData()

    def load(q: np.ndarray) -> float:
        return float(np.max(np.abs(pin.computeGeneralizedGravity(robot.model, data, robot.pinocchio_q(q)))
                            / robot.effort_limit))

    if load(middle) <= CENTRE_LOAD_FRACTION:
        return middle
    rng = np.random.default_rng(3)
    candidates = [robot.sample_configuration(rng) for _ in range(256)]
    return min(candidates, key=load)


def _within_limits(robot: Robot, build, friction: Friction | None, duration: float):
    """``(trajectory, its required torque, scale)``: ``build(scale)`` with each joint's motion
    halved (up to 6 times, then held still, scale 0) until the reference needs at most 70 % of every
    effort limit (:func:`required_torque`): a light joint with heavy friction (Talos's gripper: 1 N·m
    of Coulomb friction on a 1 N·m motor) cannot follow a sine at all."""
    scale = np.ones(robot.dof)
    for halving in range(7):
        trajectory = build(scale)
        required = required_torque(robot, trajectory, friction, duration)
        over = np.any(required > REFERENCE_LOAD_FRACTION * robot.effort_limit, axis=0)
        if not over.any():
            break
        scale = np.where(over, 0.5 * scale if halving < 5 else 0.0, scale)
    return trajectory, required, scale


def scenario_friction(robot: Robot, at_least_default: bool, q: np.ndarray, scale: float = 1.0) -> Friction | None:
    """The robot's friction × ``scale``; with ``at_least_default``, no less than 1 % (viscous, per
    rad/s) and 2 % (Coulomb) of each joint's effort limit (50 N·m where none is given), where the
    robot declares less, each default part capped so that it accelerates the joint by at most
    100 rad/s² (at 1 rad/s for the viscous part) × 1/(M0⁻¹)_ii(q): 1 % of SO-100's 35 N·m on its
    2·10⁻⁵ kg·m² gripper would be a 17,500 s⁻¹ damper. Friction added by ``scale > 1`` is a
    disturbance like any other, viscous and Coulomb parts scaled alike: at 1 rad/s it accelerates a
    joint by at most 1000 rad/s² and takes at most what is left of half its effort limit (Talos's
    1 N·m Coulomb friction × 3 would exceed its 3 N·m wrist motor and its 1 N·m gripper)."""
    viscous, coulomb = robot.viscous_friction.copy(), robot.coulomb_friction.copy()
    inertia = _inertia(robot, q)
    if at_least_default:
        effort = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, 50.0)
        cap = FRICTION_ACCELERATION_RAD_S2 * inertia
        viscous = np.maximum(viscous, np.minimum(0.01 * effort, cap))
        coulomb = np.maximum(coulomb, np.minimum(0.02 * effort, cap))
    if scale > 1:  # the added part: ≤ 1000 rad/s² per joint, and no more than the actuator has left
        effort = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, np.inf)
        room = np.maximum(DISTURBANCE_EFFORT_FRACTION * effort - viscous - coulomb, 0.0)  # N·m at 1 rad/s
        wanted = (scale - 1) * (viscous + coulomb)
        share = np.minimum(1.0, np.minimum(room, DISTURBANCE_ACCELERATION_RAD_S2 * inertia)
                           / np.where(wanted > 0, wanted, np.inf))
        viscous, coulomb = viscous * (1 + (scale - 1) * share), coulomb * (1 + (scale - 1) * share)
    else:
        viscous, coulomb = scale * viscous, scale * coulomb
    return Friction(viscous, coulomb) if np.any(viscous > 0) or np.any(coulomb > 0) else None


def _path(trajectory, duration: float, samples: int = 21) -> np.ndarray:
    """Reference positions at ``samples`` evenly spaced times in [0, duration] (samples × n)."""
    return trajectory.evaluate(np.linspace(0.0, duration, samples))[0]


def _stress_span(robot: Robot) -> np.ndarray:
    """1 rad per joint, or 80 % of a narrower range around the centre (rad)."""
    low, high = robot.position_range()
    where = centre(robot)
    return np.minimum.reduce([np.ones(robot.dof), 0.8 * (high - low), 1.6 * np.minimum(where - low, high - where)])


def require_scenario(name: str) -> str:
    """``name`` if it is a scenario; an unknown name is refused in one line."""
    if name not in SCENARIOS:
        raise FdoPinError(name, f"unknown scenario; choose from {', '.join(SCENARIOS)}")
    return name


def make_scenario(robot: Robot, name: str, friction_scale: float = 1.0, seed: int = 0) -> Scenario:
    """Build scenario ``name`` for ``robot`` (see the module docstring), its friction × ``friction_scale``
    (the reference and the disturbances are sized with it); ``seed`` draws the ``random`` one."""
    require_scenario(name)
    if name == "random":
        return random_scenario(robot, seed, friction_scale)
    n = robot.dof
    middle, half_range = _ranges(robot)
    low, high = robot.position_range()
    where = centre(robot)
    room = np.minimum(where - low, high - where)  # from the centre to the nearer limit
    if name in ("paper", "paper-mismatch"):
        amplitude = np.minimum.reduce([np.ones(n), 0.4 * half_range, 0.8 * room])  # the paper's arm: 1 rad
        friction = scenario_friction(robot, False, where, friction_scale)
        trajectory, required, scale = _within_limits(
            robot, lambda scale: Sinusoid(where, scale * amplitude, 0.2 * math.pi), friction, 10.0)
        wave = SquareWave(_capped(robot, STEP_AMPLITUDE_NM, _path(trajectory, 10.0), required), period=4.0, duty=0.5,
                          start=1.0)
        mismatch = Mismatch(last_link_mass_scale=1.2) if name == "paper-mismatch" else Mismatch()
        start_error = np.where(scale > 0, 0.1, 0.0)  # 0.1 rad, on every joint its actuator can move
        return Scenario(name, trajectory, where + start_error, np.zeros(n), 10.0, 1e-3, mismatch=mismatch,
                        friction=friction, external=(wave,), rms_start=2.0, rms_samples=641)
    if name == "stress":
        span, friction = _stress_span(robot), scenario_friction(robot, True, where, friction_scale)

        def quintic(scale: np.ndarray) -> QuinticSegments:
            start = where - 0.5 * scale * span
            return QuinticSegments(np.stack([start, start + scale * span, start]), np.array([0.0, 2.5, 5.0]))

        trajectory, required, _ = _within_limits(robot, quintic, friction, 5.0)
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, _path(trajectory, 5.0), required), start=3.0, duration=0.5)
        start = trajectory.waypoints[0]
        return Scenario(name, trajectory, start.copy(), np.zeros(n), 5.0, 1e-3, mismatch=Mismatch(last_link_mass_scale=1.2),
                        friction=friction, external=(step,))
    if name == "hold":
        return hold_scenario(robot, where, name, friction_scale)
    if name == "section7":
        rng = np.random.default_rng(7)
        times = np.arange(0.0, 81.0, 10.0)
        drawn = middle + rng.uniform(-0.5, 0.5, (times.size, n)) * np.minimum(1.0, half_range)
        drawn[0] = where
        friction = scenario_friction(robot, True, where, friction_scale)
        trajectory, required, _ = _within_limits(
            robot, lambda scale: QuinticSegments(where + scale * (drawn - where), times), friction, 80.0)
        step = Step(_capped(robot, STEP_AMPLITUDE_NM, trajectory.waypoints, required), start=40.0, duration=0.5)
        return Scenario(name, trajectory, where.copy(), np.zeros(n), 80.0, 3e-3, friction=friction, external=(step,),
                        rms_start=1.0)
    raise AssertionError(name)  # require_scenario admitted a name with no branch above


def hold_scenario(robot: Robot, position: np.ndarray, name: str, friction_scale: float = 1.0) -> Scenario:
    """Hold ``position`` (rad) for 5 s under the default friction (× ``friction_scale``) and the
    5 N·m step at t = 2 s."""
    trajectory, friction = Hold(position.copy()), scenario_friction(robot, True, position, friction_scale)
    step = Step(_capped(robot, STEP_AMPLITUDE_NM, position[None, :], required_torque(robot, trajectory, friction, 5.0)),
                start=2.0, duration=0.5)
    return Scenario(name, trajectory, position.copy(), np.zeros(robot.dof), 5.0, 1e-3, friction=friction,
                    external=(step,))


def point_to_point_scenario(robot: Robot, speed_max: np.ndarray, acceleration_max: np.ndarray,
                            name: str) -> Scenario:
    """A fast rest-to-rest quintic out and back over the stress span, as fast as ``speed_max`` and
    ``acceleration_max`` allow (rad/s, rad/s² per joint), held 1 s before, 0.5 s between, 1 s after.

    A quintic over Δ in T peaks at 1.875 Δ/T in speed and 5.77 Δ/T² in acceleration, so
    ``T = max_i max(1.875 Δ_i / v_i, (5.77 Δ_i / a_i)^½)``.
    """
    where, span = centre(robot), _stress_span(robot)
    duration_s = float(np.max(np.maximum(1.875 * span / speed_max, np.sqrt(5.77 * span / acceleration_max))))
    times = np.array([0.0, 1.0, 1.0 + duration_s, 1.5 + duration_s, 1.5 + 2 * duration_s])
    friction = scenario_friction(robot, True, where)

    def move(scale: np.ndarray) -> QuinticSegments:
        start = where - 0.5 * scale * span
        return QuinticSegments(np.stack([start, start, start + scale * span, start + scale * span, start]), times)

    trajectory, _, _ = _within_limits(robot, move, friction, float(times[-1]))
    start = trajectory.waypoints[0]
    return Scenario(name, trajectory, start.copy(), np.zeros(robot.dof), float(times[-1]) + 1.0, 1e-3,
                    friction=friction, notes={"move_duration_s": duration_s})


RANDOM_DURATION_S = 5.0
RANDOM_HOLD_S = 0.5  # the reference rests at its last waypoint for the last 0.5 s
RANDOM_SEGMENTS = (2, 4)  # quintic segments of the reference, drawn from this range (inclusive)
RANDOM_MIN_SEGMENT_S = 0.8
RANDOM_LIMIT_MARGIN = 0.1  # waypoints keep 10 % of each joint's range away from either limit
RANDOM_SPEED_FRACTION = 0.8  # the reference's speed peaks at ≤ 80 % of each velocity limit ...
RANDOM_SEGMENT_SPAN_RAD = 1.0  # ... and a segment moves a joint by ≤ 1 rad (m)
RANDOM_LAST_LINK_SCALE = (0.7, 1.3)
RANDOM_FRICTION_SCALE = (0.0, 3.0)
RANDOM_STEP_START_S = (1.0, 3.5)
RANDOM_STEP_DURATION_S = (0.1, 1.0)
RANDOM_INITIAL_ERROR_RAD = 0.1  # the paper's start error, at most, per joint
RANDOM_POSITION_NOISE_RAD = 1e-5  # noise standard deviations up to these (the check battery's)
RANDOM_VELOCITY_NOISE_RAD_S = 1e-3
QUINTIC_PEAK_SPEED = 1.875  # max over τ of d/dτ (10τ³ − 15τ⁴ + 6τ⁵)


def random_scenario(robot: Robot, seed: int, friction_scale: float = 1.0) -> Scenario:
    """One run of the Monte-Carlo family, reproducible from ``seed`` (a non-negative integer).

    5 s at 1 kHz. Drawn uniformly, the scalars first (so seed N has the same payload, friction, step
    timing and noise on any arm), then the per-joint draws:

    * the true last link's mass and inertia × s_m ∈ [0.7, 1.3] (:class:`~fdo_pin.sim.plant.Mismatch`);
    * friction × s_f ∈ [0, 3] (× ``friction_scale``) on the default friction of ``stress``
      (:func:`scenario_friction`);
    * a step disturbance ``A = ±f · a_cap`` with f ∈ [0, 1], on at t_s ∈ [1, 3.5] s for
      T_s ∈ [0.1, 1] s, where ``a_cap`` is the 5 N·m step capped per joint as every scenario's is
      (:func:`_capped`: half the torque the reference leaves, and ≤ 1000 rad/s² through M0⁻¹ along
      the reference); one f and one sign for all joints keep every cap, coupling included;
    * an initial error e₀,ᵢ ∈ [−0.1, 0.1] rad on every joint the reference moves, q(0) = q_ref(0) + e₀
      (inside the limits), q̇(0) = 0;
    * Gaussian sensor noise with standard deviations σ_q ∈ [0, 10⁻⁵] rad and σ_q̇ ∈ [0, 10⁻³] rad/s;
    * a reference of 2–4 rest-to-rest quintic segments (durations ≥ 0.8 s, drawn to end at 4.5 s,
      then held) from the scenarios' centre (:func:`centre`) through waypoints inside each joint's
      range less a 10 % margin; segment k moves joint i by at most
      ``min(1 rad, 0.8 v_max,i T_k / 1.875)``, so the reference's speed (a quintic over Δ in T peaks
      at 1.875 Δ/T) stays below 80 % of the velocity limit; then each joint's motion is shrunk
      towards the start until the reference needs ≤ 70 % of every effort limit
      (:func:`_within_limits`).

    The draws are in ``notes["drawn"]`` (and in :meth:`Scenario.describe`).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FdoPinError("seed", f"the random scenario's seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    n = robot.dof
    segments = int(rng.integers(RANDOM_SEGMENTS[0], RANDOM_SEGMENTS[1] + 1))
    link_scale, friction_draw = rng.uniform(*RANDOM_LAST_LINK_SCALE), rng.uniform(*RANDOM_FRICTION_SCALE)
    step_fraction, step_sign = rng.uniform(), rng.choice((-1.0, 1.0))
    step_start, step_duration = rng.uniform(*RANDOM_STEP_START_S), rng.uniform(*RANDOM_STEP_DURATION_S)
    position_std = rng.uniform(0.0, RANDOM_POSITION_NOISE_RAD)
    velocity_std = rng.uniform(0.0, RANDOM_VELOCITY_NOISE_RAD_S)
    error_unit = rng.uniform(-1.0, 1.0, n)
    moving = RANDOM_DURATION_S - RANDOM_HOLD_S
    durations = RANDOM_MIN_SEGMENT_S + (moving - segments * RANDOM_MIN_SEGMENT_S) * rng.dirichlet(np.ones(segments))
    moves = rng.uniform(-1.0, 1.0, (segments, n))

    low, high = robot.position_range()
    margin = RANDOM_LIMIT_MARGIN * (high - low)
    inner_low, inner_high = low + margin, high - margin
    start = np.clip(centre(robot), inner_low, inner_high)
    points = [start]
    for duration, move in zip(durations, moves):
        reach = np.minimum(RANDOM_SEGMENT_SPAN_RAD, RANDOM_SPEED_FRACTION * robot.velocity_limit * duration
                           / QUINTIC_PEAK_SPEED)
        points.append(np.clip(points[-1] + move * reach, inner_low, inner_high))  # clipping only shortens a move
    waypoints, times = np.stack(points), np.concatenate([[0.0], np.cumsum(durations)])
    friction = scenario_friction(robot, True, start, friction_draw * friction_scale)
    trajectory, required, scale = _within_limits(
        robot, lambda scale: QuinticSegments(start + scale * (waypoints - start), times), friction, RANDOM_DURATION_S)
    cap = _capped(robot, STEP_AMPLITUDE_NM, _path(trajectory, RANDOM_DURATION_S), required)
    step = Step(step_sign * step_fraction * cap, start=step_start, duration=step_duration)
    initial_error = np.where(scale > 0, RANDOM_INITIAL_ERROR_RAD * error_unit, 0.0)
    q0 = np.clip(start + initial_error, low, high)
    drawn = {
        "segments": segments, "last_link_scale": link_scale, "friction_scale": friction_draw * friction_scale,
        "step_peak_nm": float(np.max(np.abs(step.amplitude))), "step_start_s": step_start,
        "step_duration_s": step_duration, "initial_error_rad": float(np.max(np.abs(q0 - start))),
        "position_noise_std_rad": position_std, "velocity_noise_std_rad_s": velocity_std,
    }
    return Scenario("random", trajectory, q0, np.zeros(n), RANDOM_DURATION_S, 1e-3,
                    mismatch=Mismatch(last_link_mass_scale=link_scale), friction=friction, external=(step,),
                    noise=SensorNoise(position_std, velocity_std, int(seed)), seed=int(seed), notes={"drawn": drawn})
