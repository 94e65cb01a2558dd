"""Computed torque: ``τ = M0 (q̈_d − k_D ė − k_P e) + C0 q̇ + G0``.

The exact-model baseline: with a perfect model and no disturbance the error obeys
``ë + k_D ė + k_P e = 0``. k_P in s⁻², k_D in s⁻¹; defaults ω = 20 rad/s, critically damped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..parameters import Parameter
from .base import DesignPoint, LawInputs

NATURAL_FREQUENCY_RAD_S = 20.0


@dataclass(frozen=True)
class ComputedTorque:
    name: str = "computed-torque"

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("kp", "1/s²", "position gain k_P", per_joint=True, constraint="nonnegative"),
            Parameter("kd", "1/s", "velocity gain k_D", per_joint=True, constraint="nonnegative"),
        )

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        omega = NATURAL_FREQUENCY_RAD_S
        return {"kp": np.full(design.dof, omega**2), "kd": np.full(design.dof, 2 * omega)}

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        return None

    def torque(self, inputs: LawInputs) -> tuple[ca.SX, None]:
        p = inputs.p
        acceleration = inputs.a_ref - p["kd"] * inputs.e_dot - p["kp"] * inputs.e
        return ca.mtimes(inputs.mass_matrix, acceleration) + inputs.nonlinear_effects, None
