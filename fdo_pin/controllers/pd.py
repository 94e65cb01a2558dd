"""Conventional PD (D22): ``τ = −k_P e − k_D ė [+ G0]`` (the observer adds ``−M0 Ω`` for FDO-PD).

No gravity compensation, as in the paper ("conventional PD"); ``gravity_compensation = 1`` adds
``+G0`` (the ``pd_gravity`` variant). k_P in N·m/rad, k_D in N·m·s/rad. Defaults for an arbitrary
robot put each joint at a natural frequency ω = 20 rad/s, critically damped, on ``M0_ii``.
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
class PD:
    name: str = "pd"

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("kp", "N·m/rad", "proportional gain k_P", per_joint=True, constraint="nonnegative"),
            Parameter("kd", "N·m·s/rad", "derivative gain k_D", per_joint=True, constraint="nonnegative"),
            Parameter("gravity_compensation", "-", "1 adds +G0 (pd_gravity variant)", constraint="flag"),
        )

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        omega = NATURAL_FREQUENCY_RAD_S
        return {"kp": omega**2 * design.inertia_scale, "kd": 2 * omega * design.inertia_scale,
                "gravity_compensation": np.array([0.0])}

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        return None

    def torque(self, inputs: LawInputs) -> tuple[ca.SX, None]:
        p = inputs.p
        return -p["kp"] * inputs.e - p["kd"] * inputs.e_dot + p["gravity_compensation"] * inputs.gravity, None
