"""Computed torque: ``τ = M0 (q̈_d − 2ζω ė − ω² e) + C0 q̇ + G0``.

The exact-model baseline: with a perfect model and no disturbance the error obeys
``ë + 2ζω ė + ω² e = 0``. ω (``natural_frequency``) in rad/s, ζ (``damping_ratio``) unitless;
defaults ω = the design's bandwidth ω_c (the one every law gets:
:mod:`fdo_pin.control.design`), ζ = 1. Feedforward ``M0 q̈_d + C0 q̇ + G0``; feedback the rest.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..parameters import Parameter
from .base import (
    RATE_BOUND_1_S,
    DesignPoint,
    Law,
    LawInputs,
    LawTorque,
)

DAMPING_RATIO_BOUND = 100.0  # ζ: beyond this the slow pole ω/(2ζ) has all but stopped the error loop


class ComputedTorque(Law):

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("natural_frequency", "rad/s", "ω of the error dynamics", per_joint=True,
                      constraint="nonnegative", bounds=(0.0, RATE_BOUND_1_S)),
            Parameter("damping_ratio", "-", "ζ of the error dynamics", per_joint=True, constraint="nonnegative",
                      bounds=(0.0, DAMPING_RATIO_BOUND)),
        )

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        return {"natural_frequency": design.bandwidth.copy(),
                "damping_ratio": np.ones(design.dof)}

    def torque(self, inputs: LawInputs) -> LawTorque:
        p, mass_matrix = inputs.p, inputs.mass_matrix
        omega = p["natural_frequency"]
        acceleration = -(2 * p["damping_ratio"] * omega * inputs.e_dot + omega**2 * inputs.e)
        return LawTorque(feedforward=ca.mtimes(mass_matrix, inputs.a_ref) + inputs.nonlinear_effects,
                         feedback=None, signals={}, feedback_acceleration=acceleration)  # feedback M0 · acceleration
