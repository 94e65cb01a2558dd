"""Nonlinear disturbance observer (NDO), Chen's general form for eq. 4 with g2 = I (D21).

``T̂_d = z + L q̇``, ``ż = −L(z + L q̇) − L(f0(x) + b0(x) u)``, so ``dT̂_d/dt = L(T_d − T̂_d)``:
a first-order estimator with no integral action, using the same information as the FDO.
Discretized by forward Euler at the control period h: ``z_{k+1} = z_k + h ż_k``.
Initial state ``z(0) = −L q̇(0)`` so that ``T̂_d(0) = 0``. L in s⁻¹ per joint.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np

from ...errors import FdoPinError
from ..controllers.base import RATE_BOUND_1_S
from ..parameters import Parameter
from .base import Observer, ObserverInputs, StateBlock

GAIN_1_PER_S = 65.0


class NonlinearDisturbanceObserver(Observer):

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (Parameter("ndo_gain", "1/s", "observer gain L (D21)", per_joint=True, bounds=(0.0, RATE_BOUND_1_S)),)

    def state_blocks(self) -> tuple[StateBlock, ...]:
        return (StateBlock("z", 1, "rad/s²", "NDO state z, T̂_d = z + L q̇ (D21)"),)

    def default_values(self, design) -> dict[str, np.ndarray]:
        """L = 65 s⁻¹ on every arm: matched to the FDO's equivalent bandwidth L_eq ≈ 64 s⁻¹ at the
        paper's σ = 250 s⁻¹, η = 2·10⁵ s⁻² (docs/method.md §8). Not to the default FDO of other arms
        (σ = 0.5/h, η = 0.6/h² normalized, so ‖ξ‖² drops out: L_eq = (1/σ + σ/η)⁻¹ ≈ 350 s⁻¹ at 1 kHz), so on those the
        NDO-based controllers compare at less than a fifth of the FDO's bandwidth; set ``ndo_gain`` to match.
        On a late drive the design's observer period h_o grows past the control period h
        (:mod:`fdo_pin.control.design`) and L = 65 s⁻¹ · h/h_o: the NDO slows down by the factor
        the FDO does (h_o = h on the ideal drive: 65 s⁻¹)."""
        return {"ndo_gain": np.full(design.dof, GAIN_1_PER_S * design.control_period / design.observer_period)}

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        """Forward Euler of ``dT̂_d/dt = L(T_d − T̂_d)`` is stable iff ``h L < 2``."""
        h = values["control_period"][0]
        if np.any(h * values["ndo_gain"] >= 2):
            raise FdoPinError(source, f"ndo_gain = {values['ndo_gain'].tolist()} makes the NDO unstable at the "
                              f"control period {h:g} s (it needs h·ndo_gain < 2)")

    def initial_state(self, v0: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
        return -p["ndo_gain"] * v0  # T̂_d(0) = 0

    def estimate(self, state: ca.SX, inputs: ObserverInputs) -> ca.SX:
        return state + inputs.p["ndo_gain"] * inputs.v

    def step(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, dict[str, ca.SX]]:
        gain = inputs.p["ndo_gain"]
        estimate = state + gain * inputs.v
        z_next = state + inputs.dt * (-gain * estimate - gain * inputs.nominal_acceleration)
        return z_next, {}
