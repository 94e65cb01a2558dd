"""The drive simulated: a :class:`~fdo_pin.model.hardware.Hardware` resolved for one run
(:func:`resolve`) and its state through the run (:class:`Drive`, the Python loop's). This module is
the one statement of the drive's arithmetic: ``codegen/native_loop.c`` (``drive_measure``,
``drive_torque``) mirrors it operation for operation, so both loops compute the same numbers. The
model of what each key does is in :mod:`fdo_pin.model.hardware`; the flexible joints' dynamics
(rotor state, spring) are integrated by the plants (:mod:`fdo_pin.sim.plant`)."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from ..errors import FdoPinError, FdoPinWarning
from ..model.disturbances import Friction
from ..model.hardware import Hardware

MAX_LATENCY_PERIODS = 1000  # samples of command in flight at most (a 1 kHz loop 1 s late is no drive)
PERIOD_TOLERANCE = 1e-9  # relative: a feedback period this close to a multiple of dt is that multiple


@dataclass(frozen=True)
class DriveInputs:
    """A drive resolved for one robot, period and run, as the arrays both loops read (Python, C)."""

    feedback_every: int  # m: samples per measurement refresh
    quantum: np.ndarray  # (n,) encoder count per joint, rad (m); 0 = none
    difference: bool  # velocity = "difference"
    filter_gain: float  # a of y ← y + a (x − y), 1 = no filter
    delay_samples: int  # whole periods of latency
    delay_fraction: float  # s: the rest, within [0, dt)
    lag_rate: float  # ω_a, 1/s; 0 = instant
    torque_noise: np.ndarray | None  # (steps, n) N·m, or None
    stiffness: np.ndarray  # (n,) N·m/rad; inf = rigid
    damping: np.ndarray  # (n,) N·m·s/rad
    rotor_inertia: np.ndarray  # (n,) kg·m² of the flexible joints' rotors (0 on rigid joints)
    encoder_on_rotor: bool

    @property
    def flexible(self) -> np.ndarray:
        """(n,) bool: the joints with a spring between rotor and link."""
        return np.isfinite(self.stiffness)

    @property
    def spring_stiffness(self) -> np.ndarray:
        """(n,) K, N·m/rad, 0 on rigid joints (so that ``K (θ − q) + D (θ̇ − q̇)`` is 0 there)."""
        return np.where(self.flexible, self.stiffness, 0.0)

    @property
    def inverse_rotor_inertia(self) -> np.ndarray:
        """(n,) 1/B, 1/(kg·m²), 0 on rigid joints (their rotor state stays 0)."""
        return np.divide(1.0, self.rotor_inertia, out=np.zeros_like(self.rotor_inertia), where=self.flexible)

    def split_friction(self, friction: Friction | None) -> tuple[Friction | None, Friction | None]:
        """``(link, rotor)``: the joint friction on the link of rigid joints and on the rotor of
        flexible ones (coefficients 0 on the other side)."""
        if friction is None:
            return None, None
        flexible = self.flexible
        def side(keep: np.ndarray) -> Friction:
            return replace(friction, viscous=np.where(keep, friction.viscous, 0.0),
                           coulomb=np.where(keep, friction.coulomb, 0.0))
        return side(~flexible), side(flexible)


def _per_joint(value, dof: int, key: str, source: object) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 1 and array.size != dof:
        raise FdoPinError(source, f"[hardware] {key} has {array.size} values but the robot has {dof} joints")
    return np.broadcast_to(array, (dof,)).astype(float)


def resolve(hardware: Hardware, robot, dt: float, steps: int, seed: int, quantum: float = 0.0) -> DriveInputs | None:
    """The drive of ``robot`` at control period ``dt`` (s) for a run of ``steps`` samples; ``None``
    for the ideal drive. ``quantum`` is the scenario's encoder resolution (rad), kept on the joints
    the hardware gives no encoder count. Refuses (one line) a feedback period that is not a multiple of ``dt`` and
    a latency beyond :data:`MAX_LATENCY_PERIODS`; notes flexible joints left rigid."""
    if hardware.ideal:
        return None
    source, n = hardware.source, robot.dof
    period = hardware.feedback_period_s if hardware.feedback_period_s is not None else dt
    every = round(period / dt)
    if every < 1 or abs(every * dt - period) > PERIOD_TOLERANCE * period:
        raise FdoPinError(source, f"[hardware] feedback_period_s = {period:g} s is not a multiple of the control "
                                  f"period {dt:g} s")
    delay = int(math.floor(hardware.latency_s / dt * (1 + PERIOD_TOLERANCE)))
    fraction = max(0.0, hardware.latency_s - delay * dt)
    if fraction <= PERIOD_TOLERANCE * dt:
        fraction = 0.0
    if delay > MAX_LATENCY_PERIODS:
        raise FdoPinError(source, f"[hardware] latency_s = {hardware.latency_s:g} s is {delay} control periods; "
                                  f"at most {MAX_LATENCY_PERIODS} are modelled")
    quantum = hardware.encoder_counts(robot.joint_kinds, quantum)
    stiffness = _per_joint(hardware.joint_stiffness, n, "joint_stiffness", source)
    damping = _per_joint(hardware.joint_damping, n, "joint_damping", source)
    rotor = _per_joint(robot.armature if hardware.rotor_inertia is None else hardware.rotor_inertia, n,
                       "rotor_inertia", source)
    massless = np.isfinite(stiffness) & (rotor <= 0)
    if np.any(massless):
        names = ", ".join(name for name, m in zip(robot.joint_names, massless) if m)
        warnings.warn(f"{source}: [hardware] joint_stiffness on {names}: no rotor inertia (armature 0, no "
                      "rotor_inertia), so the spring carries the torque unchanged and the joint stays rigid",
                      FdoPinWarning, stacklevel=2)
        stiffness = np.where(massless, math.inf, stiffness)
    flexible = np.isfinite(stiffness)
    noise_std = _per_joint(hardware.torque_noise, n, "torque_noise", source)
    noise = None
    if np.any(noise_std > 0):
        noise = np.random.default_rng([seed, 0x746F7271]).standard_normal((steps, n)) * noise_std
    filter_hz = hardware.velocity_filter_hz
    return DriveInputs(
        feedback_every=every, quantum=quantum, difference=hardware.velocity == "difference",
        filter_gain=1.0 - math.exp(-2 * math.pi * filter_hz * every * dt) if filter_hz > 0 else 1.0,
        delay_samples=delay, delay_fraction=fraction, lag_rate=2 * math.pi * hardware.actuator_bandwidth_hz,
        torque_noise=noise, stiffness=stiffness, damping=np.where(flexible, damping, 0.0),
        rotor_inertia=np.where(flexible, rotor, 0.0), encoder_on_rotor=hardware.encoder_side == "rotor",
    )


class Drive:
    """The drive's state through one run (Python loop; ``native_loop.c`` does the same in C, on these
    very arrays): :attr:`state` (what the controller was last shown, the previous count, the
    filtered velocity, the current loop's output), :attr:`commands` in flight, and the flexible
    joints' :attr:`rotor` ``(θ, θ̇)``, which starts at ``(q0, q̇0)`` (0 on rigid joints)."""

    def __init__(self, inputs: DriveInputs, dt: float, q0: np.ndarray, v0: np.ndarray) -> None:
        self.inputs, self.dt = inputs, dt
        n = v0.size
        self.state = np.zeros((5, n))  # held q, held q̇, previous count, filtered q̇, delivered τ_a
        self.state[3] = v0  # the first differenced sample sees q̇0
        self.commands = np.zeros((inputs.delay_samples + 2, n))  # ring of the commands in flight
        flexible = inputs.flexible
        self.rotor = np.array([np.where(flexible, q0, 0.0), np.where(flexible, v0, 0.0)]) if flexible.any() else None

    def sensed(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The position and velocity at the encoder: the rotor's on flexible joints with the encoder
        on the rotor, else the link's."""
        if self.rotor is None or not self.inputs.encoder_on_rotor:
            return q, v
        flexible = self.inputs.flexible
        return np.where(flexible, self.rotor[0], q), np.where(flexible, self.rotor[1], v)

    def measure(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the controller sees at sample k, from the sensed position and velocity (noise added)."""
        d = self.inputs
        held_q, held_v, previous, filtered = self.state[:4]
        if k % d.feedback_every == 0:
            quantum = d.quantum
            q_count = np.where(quantum > 0, np.round(q / np.where(quantum > 0, quantum, 1.0)) * quantum, q)
            if k == 0:  # the filter starts at the first sample's velocity (q̇0 when differenced)
                if not d.difference:
                    filtered[:] = v
            else:
                raw = (q_count - previous) / (d.feedback_every * self.dt) if d.difference else v
                filtered[:] = filtered + d.filter_gain * (raw - filtered)
            previous[:] = q_count
            held_q[:], held_v[:] = q_count, filtered
        return held_q.copy(), held_v.copy()

    def substep_torques(self, k: int, tau: np.ndarray, substeps: int) -> np.ndarray:
        """(substeps, n): the mean torque the drive delivers over each of period k's ``substeps``
        substeps, once the command ``tau`` of sample k is sent."""
        d, dt = self.inputs, self.dt
        ring = self.commands
        ring[k % ring.shape[0]] = tau
        def command(j: int) -> np.ndarray:  # the command sent at sample j (zero before the first)
            return ring[j % ring.shape[0]] if j >= 0 else np.zeros_like(tau)
        early, late = command(k - d.delay_samples - 1), command(k - d.delay_samples)
        h = dt / substeps
        out = np.empty((substeps, tau.size))
        for j in range(substeps):
            start, stop = j * h, (j + 1) * h
            pieces = []  # (length s, command) within the substep
            if d.delay_fraction > start:
                pieces.append((min(d.delay_fraction, stop) - start, early))
            if d.delay_fraction < stop:
                pieces.append((stop - max(d.delay_fraction, start), late))
            out[j] = self._lagged(pieces, h)
        if d.torque_noise is not None:
            out += d.torque_noise[k]
        return out

    def _lagged(self, pieces: list[tuple[float, np.ndarray]], h: float) -> np.ndarray:
        """Mean of the current loop's output over the pieces (lengths summing to h); advances its state."""
        rate = self.inputs.lag_rate
        if rate == 0:
            if len(pieces) == 1:
                return pieces[0][1].copy()
            return sum(length * value for length, value in pieces) / h
        delivered = self.state[4]
        total = np.zeros_like(delivered)
        for length, value in pieces:
            decay = math.exp(-rate * length)
            total += value * length + (delivered - value) * (1.0 - decay) / rate
            delivered[:] = value + (delivered - value) * decay
        return total / h
