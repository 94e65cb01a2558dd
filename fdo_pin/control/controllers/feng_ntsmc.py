"""The NDO-NTSMC comparison law: Feng, Yu & Man (Automatica 2002) structure, D17–D20.

Surface (D17): ``s = e + C1 ė^[β/α]`` with α, β odd and 1 < β/α < 2.

``τ = τ0 + u1 + u2`` (the NDO adds ``−M0 T̂_d``, D20) with

* ``τ0 = C0 q̇ + G0 + M0 q̈_d`` (the feedforward);
* ``u1 = −(α/β) M0 C1⁻¹ ė^[2−β/α]``, which cancels ė in ṡ;
* ``u2 = −Γ w ‖s‖ ‖A‖ / ‖w‖²`` (D18), ``A = C1 diag(|ė|^{β/α−1}) M0⁻¹``, ``w = Aᵀ s``.

‖A‖ is the spectral norm for n ≤ 2 (closed form) and the Frobenius norm above, which bounds it from
above and so keeps ``sᵀṡ ≤ −(β/α)‖s‖‖A‖(Γ − ‖D̃‖)``. u2 is unbounded as some ė_i → 0, hence the
actuator limit (D19); so that it stays finite, it is computed as ``−Γ κ ŵ`` with the unit vector
``ŵ = w/‖w‖`` and ``κ = ‖s‖‖A‖/‖w‖ ≥ 1`` evaluated on s, A and w scaled to unit max-norm (which
leaves κ and ŵ unchanged and cannot underflow), κ capped at :data:`KAPPA_LIMIT`; u2 = 0 where w = 0.
Units: C1 in rad^{1−β/α}·s^{β/α}; Γ in N·m.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np

from ...errors import FdoPinError
from ...model.dynamics import tree_solve
from ...model.sidecar import JOINT_RANGES
from ..parameters import Parameter
from .adaptive_ntsmc import EXPONENT_BOUNDS, SURFACE
from .base import SHAPE_BOUND, DesignPoint, Law, LawInputs, LawTorque, signed_power

GAMMA_FRACTION_OF_EFFORT = 0.05
GAMMA_WITHOUT_LIMIT_NM = 5.0
KAPPA_LIMIT = 1e6  # ‖u2‖ ≤ 10⁶ Γ: far beyond any actuator limit, so the saturated torque is unchanged


class FengNTSMC(Law):
    diagnostics = (SURFACE,)

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("c1", "rad^(1-β/α)·s^(β/α)", "C1 of the surface (D17)", per_joint=True,
                      bounds=(1 / SHAPE_BOUND, SHAPE_BOUND)),
            Parameter("exp_alpha", "-", "α of the exponent β/α (odd)", constraint="odd", bounds=EXPONENT_BOUNDS),
            Parameter("exp_beta", "-", "β of the exponent β/α (odd)", constraint="odd", bounds=EXPONENT_BOUNDS),
            Parameter("gamma", "N·m", "Γ, the disturbance bound of u2 (D18)", constraint="nonnegative",
                      bounds=(0.0, JOINT_RANGES["effort_limit"][1])),
        )

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        limits = design.effort_limit[np.isfinite(design.effort_limit)]
        gamma = GAMMA_FRACTION_OF_EFFORT * limits.min() if limits.size else GAMMA_WITHOUT_LIMIT_NM
        return {"c1": np.full(design.dof, 0.9), "exp_alpha": np.array([3.0]), "exp_beta": np.array([5.0]),
                "gamma": np.array([gamma])}

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        ratio = values["exp_beta"][0] / values["exp_alpha"][0]
        if not 1 < ratio < 2:
            raise FdoPinError(source, f"exponents need 1 < exp_beta/exp_alpha < 2 (D17), got {ratio:g}")

    def torque(self, inputs: LawInputs) -> LawTorque:
        p, e, e_dot, mass_matrix = inputs.p, inputs.e, inputs.e_dot, inputs.mass_matrix
        n = e.numel()
        ratio = p["exp_beta"] / p["exp_alpha"]
        surface = e + p["c1"] * signed_power(e_dot, ratio)
        u1 = -ca.mtimes(mass_matrix, signed_power(e_dot, 2 - ratio) / p["c1"]) / ratio
        inverse = ca.horzcat(*[tree_solve(inputs.tree, mass_matrix, ca.SX.eye(n)[:, j]) for j in range(n)])
        a_matrix = ca.mtimes(ca.diag(p["c1"] * ca.fabs(e_dot) ** (ratio - 1)), inverse)
        s_scale, a_scale = ca.mmax(ca.fabs(surface)), ca.mmax(ca.fabs(a_matrix))
        s_unit = surface / ca.fmax(s_scale, 1e-300)
        a_unit = a_matrix / ca.fmax(a_scale, 1e-300)
        w = ca.mtimes(a_unit.T, s_unit)  # w/(max|s| max|A|): same direction, no underflow
        frobenius_squared = ca.sumsqr(a_unit)
        if n == 2:
            determinant = ca.det(a_unit)
            norm_a = ca.sqrt((frobenius_squared + ca.sqrt(ca.fmax(frobenius_squared**2 - 4 * determinant**2, 0))) / 2)
        else:
            norm_a = ca.sqrt(frobenius_squared)
        w_scale = ca.mmax(ca.fabs(w))  # w's entries can still be tiny (s far from isotropic): scaled too
        w_unit = w / ca.fmax(w_scale, 1e-300)
        norm_w = ca.norm_2(w_unit)  # in [1, √n] wherever w ≠ 0
        kappa = ca.fmin(ca.norm_2(s_unit) * norm_a / (ca.fmax(w_scale, 1e-300) * norm_w), KAPPA_LIMIT)
        u2 = ca.if_else(w_scale > 0, -p["gamma"] * kappa * w_unit / norm_w, ca.SX.zeros(n, 1))  # (D18)
        return LawTorque(
            feedforward=inputs.nonlinear_effects + ca.mtimes(mass_matrix, inputs.a_ref),  # τ0
            feedback=u1 + u2,
            signals={SURFACE.name: surface},
        )
