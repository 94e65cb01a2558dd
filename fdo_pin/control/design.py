"""Where default gains come from: the robot, the range it operates in, and the control period.

One controller per arm: every scenario, ``check`` and ``codegen`` size the defaults from the same
:class:`~fdo_pin.control.controllers.base.DesignPoint`, never from a scenario's reference.

* The **operating range** is each joint's position limits (±π where the URDF gives none) and
  speeds up to the velocity limit, kept within [π, 2π] rad/s (:data:`SPEED_SPAN_RAD_S`); a
  config's ``[operating_range]`` may narrow it (:class:`OperatingRange`). The FDO's fuzzy sets
  span it. The floor matters: Ω = Ŵᵀξ(q, q̇) feeds back ∂Ω/∂q̇ = Ŵᵀ∂ξ/∂q̇, and with SO-100's
  1 rad/s limit (sets 0.8 rad/s wide) that velocity feedback destabilized its 20 g gripper
  under a 30 % lighter payload; with ±π it tracks to 2.7 mrad.
* The **inertia scale** of joint i is the median of ``M0_ii(q)`` over :data:`INERTIA_SAMPLES`
  configurations drawn uniformly (seeded) from the position range, in kg·m² (kg for prismatic).
* The **acceleration authority** of joint i is the largest ``Σ_j |M0⁻¹(q)_ij| τ_max,j`` over the same
  samples (rad/s²): the most the actuators (or disturbances as large as them) can accelerate it,
  coupling included. Joints without an effort limit count as :data:`UNLIMITED_EFFORT_NM`.
* The **control period** h (s) is the deployment's loop period: the linear parts and the observer
  are sized to the sample rate.
* The **drive** (:class:`~fdo_pin.model.hardware.Hardware`) adds phase lag to the loop, and the
  gains are designed for it (:func:`bandwidth`, :meth:`DriveLag.observer_period`). The ideal drive keeps the
  sample-rate design.

**The bandwidth rule.** Inside its boundary layer every law's feedback is the critically damped
``ë = −ω² e − 2ω ė`` (computed torque and PD literally; the sliding-mode laws by their linear
part), a loop ``L(s) = (ω² + 2ω s)/s²`` that crosses over at ``ω_x = √(2 + √5) ω ≈ 2.058 ω`` with
a phase margin ``φ₀ = atan(2 ω_x / ω) = 76.3°``. The drive takes phase at ω_x:

``φ_drive(ω_x) = ω_x T + atan(ω_x / ω_v) + atan(ω_x / ω_a)``,

with the loop's pure delay ``T = h/2`` (the zero-order hold) ``+ latency + (m − 1) h/2`` (a
measurement held for m samples) ``+ m h/2`` (a backward difference over the m-sample refresh),
the velocity filter ``ω_v = 2π velocity_filter_hz`` and the current loop
``ω_a = 2π actuator_bandwidth_hz`` (each absent: no lag). ω_c is the largest ω that keeps
``φ₀ − φ_drive(ω_x) ≥`` :data:`PHASE_MARGIN_DEG`, and also at most

* ``0.3 / h``, the sample-rate bound (300 rad/s at 1 kHz),
* ``(½ τ_max / (M0_ii · 3 mrad))^½``, the bandwidth at which a 3 mrad error asks for half the
  effort limit (without it a heavy joint, xArm7's or Panda's shoulder, asked for 50–120 × its
  limit at the paper's 0.1 rad start, and the saturated start turned chaotic),
* the bandwidth at which one encoder count, differenced over the refresh period and filtered,
  moves the torque by :data:`COUNT_TORQUE_FRACTION` of the effort limit through the damping
  ``2ω M0_ii`` (the torque's high-frequency content from quantization),
* a third of a flexible joint's link mode ``ω_j = (K / M0_ii)^½``, the link swinging on its spring
  against a rotor the loop holds (the anti-resonance a rotor-side encoder sees; the free mode
  ``(K (1/B + 1/M0_ii))^½`` lies above it).

The **delay margin** of the design (:func:`delay_margin`) is the extra pure delay the loop takes
at crossover before its phase margin is gone: ``(φ₀ − φ_drive(ω_x)) / ω_x``.

**The observer** meets the drive in its own loop: a disturbance observer estimates ``q̈ − b0 u``,
and on a late drive the measurement shows a command's effect T_o = T + 1/ω_v + 1/ω_a after it was
sent (the lags counted as delays). Fed the command just sent, its compensation would feed back
``Q(s)(1 − e^{−sT_o})`` times the torque (``Q = σ/(s + σ)``), a loop whose gain passes 1 near
σT_o ≈ 1.6 (measured on Panda with 5 ms of lag: σ = 200 s⁻¹ left the FDO chattering at 38 % of
the wrist's limit). So the observer advances with the torque sent d = round((T_o − h/2)/h)
samples ago (:func:`command_delay`), and what it still sees is the lags' departure from a pure
delay, ``|1/(1 + jωτ) − e^{−jωτ}| ≤ 0.34`` for ``ωτ ≤ 1``. It is sized to the period
``h_o = max(h, T_o/2)`` (``h_o = h`` on the ideal drive), with the FDO's σ = 0.5/h_o and
η = 1/h_o² (0.6/h², normalized, on the ideal drive:
:meth:`~fdo_pin.control.observers.fdo.FuzzyDisturbanceObserver.default_values`): σT_o ≤ 1, where that departure keeps the loop's gain below 0.34 (a small-gain margin
of 3). On flexible joints σ also stays below a third of the lowest link mode: an observer faster
than the link's swing takes it for a disturbance and, a sample late, feeds it (UR5 on 10⁵ N·m/rad
springs, 0.01 kg·m² rotors, one sample late: σ = 500 s⁻¹ against a 180 rad/s link mode diverged).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import FdoPinError
from ..model.hardware import Hardware
from ..model.robot import Robot
from .controllers.base import DesignPoint

INERTIA_SAMPLES = 64
PHASE_MARGIN_DEG = 45.0  # what the linear loop keeps after the drive's phase lag at crossover
BANDWIDTH_TIMES_PERIOD = 0.3  # ω_c h at most: the loop's linear bandwidth as a fraction of the sample rate
LINEAR_ERROR_RAD = 3e-3  # ω_c at most the bandwidth at which a 3 mrad error asks for ...
LINEAR_TORQUE_FRACTION = 0.5  # ... half of the joint's effort limit
COUNT_TORQUE_FRACTION = 0.025  # one differenced encoder count moves the torque by at most 2.5 % of the limit
JOINT_MODE_FRACTION = 1 / 3  # ω_c at most a third of a flexible joint's first mode
CROSSOVER_PER_BANDWIDTH = math.sqrt(2 + math.sqrt(5))  # ω_x / ω of the critically damped loop
PHASE_MARGIN_IDEAL_RAD = math.atan(2 * CROSSOVER_PER_BANDWIDTH)  # φ₀, 76.3°
UNLIMITED_EFFORT_NM = 1e3
SPEED_SPAN_RAD_S = (math.pi, 2 * math.pi)  # velocity sets span ±v_limit within this (finger_edu declares 1000)
RANGE_KEYS = {
    "position_lower": "rad (m), per joint or one value, ≥ the joint's lower limit",
    "position_upper": "rad (m), per joint or one value, ≤ the joint's upper limit",
    "velocity_max": "rad/s (m/s), per joint or one value, > 0",
}


@dataclass(frozen=True)
class OperatingRange:
    """Where the arm will run: position bounds and largest speed per joint (rad, rad/s)."""

    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_max: np.ndarray


def full_range(robot: Robot) -> OperatingRange:
    """The whole joint range: URDF limits (±π where none), speeds to the velocity limit kept within
    [π, 2π] rad/s."""
    return OperatingRange(*robot.position_range(), np.clip(robot.velocity_limit, *SPEED_SPAN_RAD_S))


def operating_range(robot: Robot, table: Mapping, source: object) -> OperatingRange:
    """The full range narrowed by a config's ``[operating_range]`` table (validated here)."""
    unknown = sorted(set(table) - set(RANGE_KEYS))
    if unknown:
        raise FdoPinError(source, f"[operating_range] unknown key(s) {unknown}; known: {sorted(RANGE_KEYS)}")
    whole = full_range(robot)
    values = {}
    for key, default in vars(whole).items():
        raw = table.get(key, default)
        try:
            array = np.broadcast_to(np.asarray(raw, dtype=float), (robot.dof,)).copy()
        except (TypeError, ValueError):
            raise FdoPinError(source, f"[operating_range] {key} needs 1 or {robot.dof} numbers, got {raw!r}") from None
        if not np.all(np.isfinite(array)):
            raise FdoPinError(source, f"[operating_range] {key} must be finite, got {array.tolist()}")
        values[key] = array
    narrowed = OperatingRange(**values)
    if np.any(narrowed.position_lower < whole.position_lower - 1e-12) or np.any(
            narrowed.position_upper > whole.position_upper + 1e-12):
        raise FdoPinError(source, "[operating_range] positions must lie within the joint limits "
                          f"{whole.position_lower.tolist()} .. {whole.position_upper.tolist()}")
    if np.any(narrowed.position_lower >= narrowed.position_upper):
        raise FdoPinError(source, "[operating_range] needs position_lower < position_upper on every joint")
    if np.any(narrowed.velocity_max <= 0):
        raise FdoPinError(source, "[operating_range] velocity_max must be positive")
    return narrowed


def _mass_matrices(robot: Robot, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """M0(q) (samples × n × n) at :data:`INERTIA_SAMPLES` configurations drawn uniformly, seeded."""
    rng = np.random.default_rng(0)
    data = robot.model.createData()
    return np.array([robot.mass_matrix(rng.uniform(lower, upper), data) for _ in range(INERTIA_SAMPLES)])


@dataclass(frozen=True)
class DriveLag:
    """The phase the drive takes from the loop (see the module docstring)."""

    delay_s: float  # T: the pure delay, zero-order hold included
    velocity_filter_rad_s: float  # ω_v, inf for none
    current_loop_rad_s: float  # ω_a, inf for none
    count_rad_s: np.ndarray  # per joint: one encoder count differenced and filtered, rad/s (0: none)
    joint_mode_rad_s: np.ndarray  # per joint: the link mode of a flexible joint, (K/M0_ii)^½, inf for rigid

    def phase(self, omega: np.ndarray | float) -> np.ndarray:
        """φ_drive(ω), rad."""
        return (omega * self.delay_s + np.arctan(omega / self.velocity_filter_rad_s)
                + np.arctan(omega / self.current_loop_rad_s))

    @property
    def effect_delay_s(self) -> float:
        """T_o = T + 1/ω_v + 1/ω_a: from a command to its effect in the measurement, the lags counted
        as delays, s."""
        return self.delay_s + 1 / self.velocity_filter_rad_s + 1 / self.current_loop_rad_s

    def observer_period(self, control_period: float) -> float:
        """h_o = max(h, T_o / 2, 0.5 / (ω_j/3)), s: σ = 0.5/h_o stays below a third of every link mode."""
        return max(control_period, self.effect_delay_s / 2, 0.5 / (JOINT_MODE_FRACTION * float(np.min(self.joint_mode_rad_s))))


def drive_lag(robot: Robot, control_period: float, hardware: Hardware, inertia: np.ndarray) -> DriveLag:
    """The :class:`DriveLag` of ``hardware`` at ``control_period`` (s); ``inertia`` is M0_ii (kg·m²)."""
    h, n = control_period, robot.dof
    every = max(1, round((hardware.feedback_period_s or h) / h))
    delay = h / 2 + hardware.latency_s + (every - 1) * h / 2
    difference = hardware.velocity == "difference"
    if difference:
        delay += every * h / 2
    filter_rad_s = 2 * math.pi * hardware.velocity_filter_hz if hardware.velocity_filter_hz > 0 else math.inf
    current_rad_s = 2 * math.pi * hardware.actuator_bandwidth_hz if hardware.actuator_bandwidth_hz > 0 else math.inf
    count = hardware.encoder_counts(robot.joint_kinds)
    if difference:  # one count over the refresh period, through the filter's first-sample gain
        gain = 1 - math.exp(-filter_rad_s * every * h)  # 1 without a filter (ω_v = inf)
        count = count / (every * h) * gain
    else:
        count = np.zeros(n)
    stiffness = np.broadcast_to(hardware.joint_stiffness, (n,))
    rotor = np.broadcast_to(robot.armature if hardware.rotor_inertia is None else hardware.rotor_inertia, (n,))
    mode = np.where(np.isfinite(stiffness) & (rotor > 0), np.sqrt(stiffness / inertia), math.inf)
    return DriveLag(delay, filter_rad_s, current_rad_s, count, mode)


def command_delay(robot: Robot, control_period: float, hardware: Hardware) -> int:
    """Samples d between a command and its effect in the measurement: the latency, the current
    loop's lag 1/ω_a, and the measurement's own delay (a held refresh, a backward difference, the
    velocity filter 1/ω_v), rounded. The observer advances with the torque sent d samples ago."""
    if hardware.ideal:
        return 0
    lag = drive_lag(robot, control_period, hardware, np.ones(robot.dof))
    return int(round((lag.effect_delay_s - control_period / 2) / control_period))


def bandwidth(robot: Robot, control_period: float, inertia: np.ndarray, lag: DriveLag | None) -> np.ndarray:
    """ω_c per joint, rad/s (the module docstring's rule); ``lag`` None is the ideal drive."""
    effort = robot.effort_limit
    omega = np.minimum(BANDWIDTH_TIMES_PERIOD / control_period,
                       np.sqrt(LINEAR_TORQUE_FRACTION * effort / (inertia * LINEAR_ERROR_RAD)))
    if lag is None:
        return omega
    budget = PHASE_MARGIN_IDEAL_RAD - math.radians(PHASE_MARGIN_DEG)
    low, high = 0.0, BANDWIDTH_TIMES_PERIOD / control_period  # the phase grows with ω: bisect ω_x
    for _ in range(100):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if lag.phase(CROSSOVER_PER_BANDWIDTH * middle) <= budget else (low, middle)
    omega = np.minimum(omega, low)
    with np.errstate(divide="ignore"):  # no count (0): no bound (inf), the effort limit being > 0
        count_bound = COUNT_TORQUE_FRACTION * effort / (2 * inertia * lag.count_rad_s)
    return np.minimum(np.minimum(omega, count_bound), JOINT_MODE_FRACTION * lag.joint_mode_rad_s)


def delay_margin(design: DesignPoint, lag: DriveLag | None = None) -> np.ndarray:
    """Per joint, the pure delay (s) the linear loop at ``design.bandwidth`` takes beyond the drive's
    lag before its phase margin is gone: ``(φ₀ − φ_drive(ω_x)) / ω_x`` (φ_drive: the zero-order hold
    alone on the ideal drive)."""
    crossover = CROSSOVER_PER_BANDWIDTH * design.bandwidth
    taken = lag.phase(crossover) if lag is not None else crossover * design.control_period / 2
    return (PHASE_MARGIN_IDEAL_RAD - taken) / crossover


def design_point(robot: Robot, control_period: float, where: OperatingRange | None = None,
                 hardware: Hardware | None = None) -> DesignPoint:
    """The :class:`DesignPoint` of ``robot`` run at ``control_period`` (s) over ``where`` on
    ``hardware`` (default: the robot's own, its sidecar's ``[hardware]``)."""
    where = where or full_range(robot)
    hardware = robot.hardware if hardware is None else hardware
    matrices = _mass_matrices(robot, where.position_lower, where.position_upper)
    effort = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, UNLIMITED_EFFORT_NM)
    authority = np.max(np.abs(np.linalg.inv(matrices)) @ effort, axis=0)
    inertia = np.median(np.diagonal(matrices, axis1=1, axis2=2), axis=0)
    lag = None if hardware.ideal else drive_lag(robot, control_period, hardware, inertia)
    return DesignPoint(
        dof=robot.dof,
        inertia_scale=inertia,
        acceleration_authority=authority,
        effort_limit=robot.effort_limit.copy(),
        viscous_friction=robot.viscous_friction.copy(),
        coulomb_friction=robot.coulomb_friction.copy(),
        control_period=control_period,
        position_low=where.position_lower.copy(),
        position_high=where.position_upper.copy(),
        speed_max=where.velocity_max.copy(),
        bandwidth=bandwidth(robot, control_period, inertia, lag),
        observer_period=control_period if lag is None else lag.observer_period(control_period),
        drive=hardware.table(),
        command_delay=command_delay(robot, control_period, hardware),
    )
