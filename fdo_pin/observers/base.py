"""The observer contract: a discrete-time disturbance estimator inside the controller step.

An observer estimates the lumped disturbance ``T_d`` of eq. 4 (rad/s²,
``q̈ = f(x) + b(x) u + T_d``) from the measured state and the nominal model. Its state is
explicit: the controller Function takes it in and returns the next one. Each observer is
discretized by forward Euler at the control period ``dt`` (parameter ``control_period``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from ..parameters import Parameter


@dataclass(frozen=True)
class ObserverInputs:
    """What an observer sees at one sample (all SX, per joint)."""

    q: ca.SX  # measured position, rad
    v: ca.SX  # measured velocity, rad/s
    nominal_acceleration: ca.SX  # f0(x) + b0(x) u with the applied u, rad/s²
    dt: ca.SX  # control period, s
    p: dict[str, ca.SX]  # parameter slices by name


class Observer(Protocol):
    """A disturbance observer: ``estimate`` gives Ω, ``step`` the next state."""

    name: str

    def parameters(self, dof: int) -> tuple[Parameter, ...]: ...

    def state_size(self, dof: int) -> int: ...

    def default_values(self, design) -> dict[str, np.ndarray]:
        """Defaults for this observer's parameters (``design``: a controllers.base.DesignPoint)."""
        ...

    def initial_state(self, v0: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
        """The state at t = 0 for the measured velocity ``v0`` (symbolic, so C code has it too)."""
        ...

    def estimate(self, state: ca.SX, inputs: ObserverInputs) -> ca.SX:
        """Ω, the disturbance estimate (rad/s², n)."""
        ...

    def step(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, ca.SX]:
        """``(state_next, weight_norms)``; weight_norms are ‖ŵ_i‖ (rad/s²), zeros without weights."""
        ...
