"""Reference trajectories with analytic derivatives: ``evaluate(t) -> (q, q̇, q̈)``, each (N, n).

* :class:`Sinusoid`: ``q_d = offset + amplitude sin(ω t)`` (the paper's sin(0.2πt) on every joint);
* :class:`QuinticSegments`: minimum-jerk segments through joint waypoints, at rest at each waypoint,
  so the reference stays between its waypoints (inside the limits when the waypoints are);
* :class:`Hold`: a constant position;
* :class:`Recorded`: a trajectory known at samples (a recorded bag, :mod:`fdo_pin.runlog.openloop`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Sinusoid:
    """``q_d(t) = offset + amplitude · sin(frequency · t)`` (rad, rad, rad/s)."""

    offset: np.ndarray
    amplitude: np.ndarray
    frequency_rad_s: float

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        phase = self.frequency_rad_s * np.asarray(t, dtype=float)[:, None]
        w = self.frequency_rad_s
        return (
            self.offset + self.amplitude * np.sin(phase),
            self.amplitude * w * np.cos(phase),
            -self.amplitude * w**2 * np.sin(phase),
        )


@dataclass(frozen=True)
class QuinticSegments:
    """Rest-to-rest quintic segments: waypoints (m+1, n) reached at times (m+1,), s.

    On each segment ``q = q_a + (q_b − q_a)(10τ³ − 15τ⁴ + 6τ⁵)``, ``τ = (t − t_a)/(t_b − t_a)``;
    the position is held at the last waypoint afterwards.
    """

    waypoints: np.ndarray
    times: np.ndarray

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(np.asarray(t, dtype=float), self.times[0], self.times[-1])
        index = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        start, duration = self.times[index], np.diff(self.times)[index]
        tau = ((t - start) / duration)[:, None]
        delta = (self.waypoints[index + 1] - self.waypoints[index])
        shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        rate = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration[:, None]
        curvature = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration[:, None] ** 2
        return self.waypoints[index] + delta * shape, delta * rate, delta * curvature


@dataclass(frozen=True)
class Hold:
    """``q_d(t) = position`` (rad)."""

    position: np.ndarray

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        count = np.asarray(t).size
        zeros = np.zeros((count, self.position.size))
        return np.tile(self.position, (count, 1)), zeros, zeros.copy()


def soft_start(t: np.ndarray, position_offset: np.ndarray, velocity_offset: np.ndarray,
               duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the soft start adds to a reference: ``(q, q̇, q̈)`` offsets, each (N, n), that start the
    reference at the measured state and vanish by ``duration`` (s).

    With ``s = t / T``, ``Δq = q(0) − q_d(0)`` and ``Δv = q̇(0) − q̇_d(0)``, the offset is
    ``Δq b(s) + Δv T c(s)``, ``b = 1 − 10s³ + 15s⁴ − 6s⁵`` and ``c = s − 6s³ + 8s⁴ − 3s⁵``: at t = 0
    it is ``Δq`` with slope ``Δv`` and no curvature, so the first sample sees no error and no
    acceleration step; at T it and its first two derivatives are zero, so the reference joins the
    task's smoothly. Zero for t ≥ T.
    """
    s = np.clip(np.asarray(t, dtype=float) / duration, 0.0, 1.0)[:, None]
    b = 1 - 10 * s**3 + 15 * s**4 - 6 * s**5
    db = (-30 * s**2 + 60 * s**3 - 30 * s**4) / duration
    ddb = (-60 * s + 180 * s**2 - 120 * s**3) / duration**2
    c = duration * (s - 6 * s**3 + 8 * s**4 - 3 * s**5)
    dc = 1 - 18 * s**2 + 32 * s**3 - 15 * s**4
    ddc = (-36 * s + 96 * s**2 - 60 * s**3) / duration
    dq, dv = np.asarray(position_offset)[None, :], np.asarray(velocity_offset)[None, :]
    return dq * b + dv * c, dq * db + dv * dc, dq * ddb + dv * ddc


@dataclass(frozen=True)
class Recorded:
    """Positions and velocities known at ``times`` (N,) s, increasing; (N, n) rad, rad/s.

    The acceleration is the velocity differenced, ``numpy.gradient``: second-order central
    differences on the (possibly uneven) times, one-sided at both ends. Between samples each is
    interpolated linearly (exact at the samples), and held at the first and last sample outside.
    """

    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "acceleration", np.gradient(self.velocity, self.times, axis=0))

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        return tuple(np.stack([np.interp(t, self.times, column) for column in values.T], axis=1)
                     for values in (self.position, self.velocity, self.acceleration))
