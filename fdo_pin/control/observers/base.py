"""The observer contract: a discrete-time disturbance estimator inside the controller step.

An observer estimates the lumped disturbance ``T_d`` of eq. 4 (rad/s²,
``q̈ = f(x) + b(x) u + T_d``) from the measured state and the nominal model. Its state is
explicit: the controller Function takes it in and returns the next one, advanced over the control
period h (parameter ``control_period``) by the observer's own discretization (each observer's
docstring states it). A subclass declares its parameters, state blocks and diagnostics (its name
is its key in :data:`fdo_pin.control.observers.OBSERVERS`), and writes its equations in :meth:`Observer.estimate` and :meth:`Observer.step`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...signals import Signal
from ..parameters import Parameter

OMEGA = Signal("omega", "rad/s²", "disturbance estimate Ω", "Ω", "disturbance_estimate")


@dataclass(frozen=True)
class ObserverInputs:
    """What an observer sees at one sample (all SX, per joint)."""

    q: ca.SX  # measured position, rad
    v: ca.SX  # measured velocity, rad/s
    q_ref: ca.SX  # reference position, rad
    v_ref: ca.SX  # reference velocity, rad/s
    nominal_acceleration: ca.SX  # f0(x) + b0(x) u with the applied u, rad/s²
    dt: ca.SX  # control period, s
    p: dict[str, ca.SX]  # parameter slices by name


@dataclass(frozen=True)
class StateBlock:
    """A named block of the observer state: ``rows × dof`` values, column-major (one column per joint)."""

    name: str
    rows: int  # values per joint
    unit: str
    doc: str


class Observer(abc.ABC):
    """A disturbance observer: ``estimate`` gives Ω (rad/s²), ``step`` the next state."""

    diagnostics: tuple[Signal, ...] = (OMEGA,)  # Ω first; subclasses append their own

    @classmethod
    def for_robot(cls, dof: int, rule_base: str | None = None) -> Observer:
        """The observer for a ``dof``-joint robot (``rule_base`` matters only to fuzzy observers)."""
        return cls()

    @abc.abstractmethod
    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        """The observer's parameters (names, units, constraints)."""

    @abc.abstractmethod
    def state_blocks(self) -> tuple[StateBlock, ...]:
        """The layout of the state vector, in order."""

    def state_size(self, dof: int) -> int:
        """Floats of the state vector for ``dof`` joints: Σ rows × dof over the blocks."""
        return sum(block.rows for block in self.state_blocks()) * dof

    @abc.abstractmethod
    def default_values(self, design) -> dict[str, np.ndarray]:
        """Defaults for this observer's parameters (``design``: a controllers.base.DesignPoint)."""

    def validate(self, values, source: object) -> None:
        """Cross-parameter checks (``values``: every checked parameter of the controller); none by default."""

    @abc.abstractmethod
    def initial_state(self, v0: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
        """The state at t = 0 for the measured velocity ``v0`` (symbolic, so C code has it too)."""

    @abc.abstractmethod
    def estimate(self, state: ca.SX, inputs: ObserverInputs) -> ca.SX:
        """Ω, the disturbance estimate (rad/s², n)."""

    @abc.abstractmethod
    def step(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, dict[str, ca.SX]]:
        """``(state_next, signals)``: one n-vector per diagnostic after Ω."""

    def finiteness_witness(self, state_next: ca.SX, signals: dict[str, ca.SX]) -> ca.SX:
        """Entries that are all finite exactly when ``state_next`` is, for every input the step accepts
        (its status tests these in place of the whole state); ``state_next`` itself by default."""
        return state_next
