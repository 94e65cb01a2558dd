"""The proposed adaptive nonsingular terminal sliding-mode law, eqs. 16–22.

Surface (16): ``s = e + α⁻¹ e^[g/h] + β⁻¹ ė^[p/q]`` with g, h, p, q odd, 1 < p/q < 2, g/h > p/q.

Torque form of (22) with the nominal model (the observer adds ``−M0 Ω``, D13):

``τ = M0 [q̈_d − β (q/p) ė^[2−p/q] (1 + α⁻¹ (g/h) |e|^{g/h−1})
          − ε/(1 + c‖e‖₁) sw(s) − (k + c‖e‖₁) s] + C0 q̇ + G0``

* the adaptive exponential reaching law (20) with ``‖e‖₁ = Σ|e_i|`` (D14), applied on the ë
  channel (D15); the adaptive gain is bounded: ‖e‖₁ enters (20) clipped at ``error_norm_limit``
  (a departure from (20) as printed, inactive while ‖e‖₁ < 1 rad, e.g. at the paper's 0.2 rad start);
* ``sw(s) = sgn(s)`` as printed, or ``sat(s/φ)`` when the boundary layer φ > 0 (docs/method.md §9);
* ``ė^[2−p/q]`` exactly as printed, or regularized ``ė (ė² + δ²)^{(1−p/q)/2}`` when δ > 0 (§7);
  the printed power is non-Lipschitz at ė = 0 and chatters under a zero-order hold.

Feedforward ``M0 q̈_d + C0 q̇ + G0``; feedback ``−M0 [equivalent + reaching]``.
Units: e in rad; α in rad^{g/h−1}; β in (rad/s)^{p/q}/rad; ε in rad/s²; k in s⁻²; c in s⁻²/rad as
it enters ``k + c‖e‖₁`` (in ``ε/(1 + c‖e‖₁)`` the same number acts in 1/rad: eq. 20 as printed
uses one c for both, so its units do not balance; fdo-pin keeps the paper's single c).
Defaults for an arbitrary robot: see :meth:`AdaptiveNTSMC.default_values`.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np

from ...errors import FdoPinError
from ...signals import Signal
from ..parameters import Parameter
from .base import (
    ACCELERATION_BOUND_RAD_S2,
    INPUT_BOUND,
    RATE_BOUND_1_S,
    RATE_SQUARED_BOUND,
    SHAPE_BOUND,
    DesignPoint,
    Law,
    LawInputs,
    LawTorque,
    signed_power,
)

# Defaults for robots without [controller] gains in their sidecar (see default_values).
EPSILON_TORQUE_NM = 5.0
DAMPING_RATIO = 1.0
REGULARIZATION_RAD_S = 1.0  # δ: the ė power is linear below about 1 rad/s, the joint speeds that matter
ERROR_NORM_LIMIT_RAD = 1.0
EXP_P, EXP_Q = 5.0, 3.0  # p/q = 5/3 as for the paper's arm (D24)
EXPONENT_BOUNDS = (1.0, 99.0)  # an odd exponent's numerator or denominator
SMALLEST_DELTA_RAD_S = 1e-150  # δ below this is the exact power: δ² (and x² + δ²) must not underflow to 0
SURFACE = Signal("s", "rad", "sliding surface s (eq. 16, D17)", "s", "sliding_surface")


def switching(s: ca.SX, phi: ca.SX) -> ca.SX:
    """``sgn(s)`` where φ = 0, else ``sat(s/φ)``."""
    return ca.if_else(phi > 0, ca.fmin(1, ca.fmax(-1, s / ca.fmax(phi, 1e-300))), ca.sign(s))


def regularized_power(x: ca.SX, exponent: ca.SX, delta: ca.SX) -> ca.SX:
    """``x (x² + δ²)^{(a−1)/2}`` where δ ≥ :data:`SMALLEST_DELTA_RAD_S` (smooth), ``x^[a] = sgn(x)|x|^a``
    below (exact: δ = 0, and any δ whose square underflows, where the two forms agree anyway).

    Both forms are finite for every finite x: the smooth one because x² + δ² ≥ δ² ≥ 1e-300, the
    exact one because a = 2 − p/q > 0. (Writing the exact case as ``x (x²)^{(a−1)/2}`` would give
    ``1e-200 · 0^{−1/3} = inf`` once x² underflows; so would the smooth one with δ = 1e-200.)
    """
    smooth = x * (x**2 + delta**2) ** ((exponent - 1) / 2)
    return ca.if_else(delta >= SMALLEST_DELTA_RAD_S, smooth, signed_power(x, exponent))


class AdaptiveNTSMC(Law):
    diagnostics = (SURFACE,)

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("alpha", "rad^(g/h-1)", "α of the surface (16)", per_joint=True,
                      bounds=(1 / SHAPE_BOUND, SHAPE_BOUND)),
            Parameter("beta", "(rad/s)^(p/q)/rad", "β of the surface (16)", per_joint=True,
                      bounds=(1 / SHAPE_BOUND, RATE_BOUND_1_S * SHAPE_BOUND)),
            Parameter("exp_g", "-", "g of the exponent g/h (odd)", constraint="odd", bounds=EXPONENT_BOUNDS),
            Parameter("exp_h", "-", "h of the exponent g/h (odd)", constraint="odd", bounds=EXPONENT_BOUNDS),
            Parameter("exp_p", "-", "p of the exponent p/q (odd)", constraint="odd", bounds=EXPONENT_BOUNDS),
            Parameter("exp_q", "-", "q of the exponent p/q (odd)", constraint="odd", bounds=EXPONENT_BOUNDS),
            Parameter("epsilon", "rad/s²", "ε of the reaching law (20)", per_joint=True, constraint="nonnegative",
                      bounds=(0.0, ACCELERATION_BOUND_RAD_S2)),
            Parameter("k", "1/s²", "k of the reaching law (20)", per_joint=True, constraint="nonnegative",
                      bounds=(0.0, RATE_SQUARED_BOUND)),
            Parameter("c", "1/(s²·rad)", "c of the adaptive reaching law (20)", constraint="nonnegative",
                      bounds=(0.0, RATE_SQUARED_BOUND)),
            Parameter("error_norm_limit", "rad", "‖e‖₁ is clipped at this in (20): the adaptive gain is bounded",
                      bounds=(1 / SHAPE_BOUND, INPUT_BOUND)),
            Parameter("phi", "rad", "boundary layer φ of sat(s/φ); 0 = sgn", per_joint=True,
                      constraint="nonnegative", bounds=(0.0, INPUT_BOUND)),
            Parameter("delta", "rad/s", "regularization δ of ė^[2−p/q]; 0 = exact", per_joint=True,
                      constraint="nonnegative", bounds=(0.0, INPUT_BOUND)),
        )

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        """Gains any arm can start from: torque-scaled switching, sample-rate-sized linear part.

        * ``ε_i = ε_τ / M0_ii`` with ε_τ = 5 N·m: the switching action is the same torque on every
          joint, so a light wrist is not under-gained against torque disturbances.
        * Inside the boundary layer the law is linear, ``ë ≈ −K e − D ė``. K = ω_c², D = 2ζω_c per
          joint with the design's bandwidth ω_c (:mod:`fdo_pin.control.design`: the sample rate, the
          actuator's authority at a 3 mrad error, and the drive's phase lag bound it; every law gets
          the same ω_c). K is split as ``k = K/2`` and ``ε/φ = K/2`` (so
          ``φ_i = 2 ε_i / K_i``); δ = 1 rad/s keeps the regularized ``β (q/p) ė^[2−p/q]`` term linear
          over the speeds that matter, and β makes its slope D (the surface's ``ė^[p/q]/β`` term is
          then softer than D up to 1 rad/s).
        * α = 3, g/h = 7/3, p/q = 5/3 and c = 5 as for the paper's arm (D24, docs/method.md §8);
          ‖e‖₁ is clipped at 1 rad in (20).
        """
        n, inertia = design.dof, design.inertia_scale
        p_over_q = EXP_P / EXP_Q
        omega = design.bandwidth
        stiffness, damping = omega**2, 2 * DAMPING_RATIO * omega
        epsilon = EPSILON_TORQUE_NM / inertia
        delta = REGULARIZATION_RAD_S
        beta = damping * p_over_q / delta ** (1 - p_over_q)  # slope of β (q/p) ė (ė² + δ²)^{(1−p/q)/2} at 0 = D
        return {
            "alpha": np.full(n, 3.0), "beta": beta,
            "exp_g": np.array([7.0]), "exp_h": np.array([3.0]), "exp_p": np.array([EXP_P]), "exp_q": np.array([EXP_Q]),
            "epsilon": epsilon, "k": stiffness / 2, "c": np.array([5.0]),
            "error_norm_limit": np.array([ERROR_NORM_LIMIT_RAD]),
            "phi": 2 * epsilon / stiffness, "delta": np.full(n, delta),
        }

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        g_over_h = values["exp_g"][0] / values["exp_h"][0]
        p_over_q = values["exp_p"][0] / values["exp_q"][0]
        if not 1 < p_over_q < 2:
            raise FdoPinError(source, f"exponents need 1 < p/q < 2 (eq. 16), got p/q = {p_over_q:g}")
        if not g_over_h > p_over_q:
            raise FdoPinError(source, f"exponents need g/h > p/q (eq. 16), got g/h = {g_over_h:g}, p/q = {p_over_q:g}")

    def torque(self, inputs: LawInputs) -> LawTorque:
        p, e, e_dot = inputs.p, inputs.e, inputs.e_dot
        g_over_h, p_over_q = p["exp_g"] / p["exp_h"], p["exp_p"] / p["exp_q"]
        abs_e_power = ca.fabs(e) ** (g_over_h - 1) / p["alpha"]  # α⁻¹ |e|^{g/h−1}; α⁻¹ e^[g/h] = e × it (one pow)
        surface = e + e * abs_e_power + signed_power(e_dot, p_over_q) / p["beta"]  # (16)
        equivalent = (
            p["beta"] / p_over_q
            * regularized_power(e_dot, 2 - p_over_q, p["delta"])
            * (1 + g_over_h * abs_e_power)
        )  # (17)
        error_norm = ca.fmin(ca.sum1(ca.fabs(e)), p["error_norm_limit"])  # ‖e‖₁ (D14), bounded
        reaching = (
            p["epsilon"] / (1 + p["c"] * error_norm) * switching(surface, p["phi"])
            + (p["k"] + p["c"] * error_norm) * surface
        )  # (20), (21)
        return LawTorque(
            feedforward=ca.mtimes(inputs.mass_matrix, inputs.a_ref) + inputs.nonlinear_effects,
            feedback=None,
            signals={SURFACE.name: surface},
            feedback_acceleration=-(equivalent + reaching),  # (22): the feedback is M0 times it
        )
