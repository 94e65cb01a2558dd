"""The NDO-NTSMC comparison law: Feng, Yu & Man (Automatica 2002) structure, D17–D20.

Surface (D17): ``s = e + C1 ė^[β/α]`` with α, β odd and 1 < β/α < 2.

``τ = τ0 + u1 + u2`` (the NDO adds ``−M0 T̂_d``, D20) with

* ``τ0 = C0 q̇ + G0 + M0 q̈_d``;
* ``u1 = −(α/β) M0 C1⁻¹ ė^[2−β/α]``, which cancels ė in ṡ;
* ``u2 = −Γ w ‖s‖ ‖A‖ / ‖w‖²`` (D18), ``A = C1 diag(|ė|^{β/α−1}) M0⁻¹``, ``w = Aᵀ s``.

‖A‖ is the spectral norm for n ≤ 2 (closed form) and the Frobenius norm above, which bounds it from
above and so keeps ``sᵀṡ ≤ −(β/α)‖s‖‖A‖(Γ − ‖D̃‖)``. u2 is unbounded as some ė_i → 0, hence the
actuator limit (D19). Units: C1 in s^{β/α}·rad^{1−β/α}; Γ in N·m.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..dynamics import tree_solve
from ..errors import FdoPinError
from ..parameters import Parameter
from .base import DesignPoint, LawInputs, signed_power

GAMMA_FRACTION_OF_EFFORT = 0.05
GAMMA_WITHOUT_LIMIT_NM = 5.0


@dataclass(frozen=True)
class FengNTSMC:
    name: str = "feng-ntsmc"

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("c1", "s^(β/α)", "C1 of the surface (D17)", per_joint=True),
            Parameter("alpha", "-", "α of the exponent β/α (odd)", constraint="odd"),
            Parameter("beta", "-", "β of the exponent β/α (odd)", constraint="odd"),
            Parameter("gamma", "N·m", "Γ, the disturbance bound of u2 (D18)", constraint="nonnegative"),
        )

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        limits = design.effort_limit[np.isfinite(design.effort_limit)]
        gamma = GAMMA_FRACTION_OF_EFFORT * limits.min() if limits.size else GAMMA_WITHOUT_LIMIT_NM
        return {"c1": np.full(design.dof, 0.9), "alpha": np.array([3.0]), "beta": np.array([5.0]),
                "gamma": np.array([gamma])}

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        ratio = values["beta"][0] / values["alpha"][0]
        if not 1 < ratio < 2:
            raise FdoPinError(source, f"exponents need 1 < beta/alpha < 2 (D17), got {ratio:g}")

    def torque(self, inputs: LawInputs) -> tuple[ca.SX, ca.SX]:
        p, e, e_dot, mass_matrix = inputs.p, inputs.e, inputs.e_dot, inputs.mass_matrix
        n = e.numel()
        ratio = p["beta"] / p["alpha"]
        surface = e + p["c1"] * signed_power(e_dot, ratio)
        tau0 = inputs.nonlinear_effects + ca.mtimes(mass_matrix, inputs.a_ref)
        u1 = -ca.mtimes(mass_matrix, signed_power(e_dot, 2 - ratio) / p["c1"]) / ratio
        inverse = ca.horzcat(*[tree_solve(inputs.tree, mass_matrix, ca.SX.eye(n)[:, j]) for j in range(n)])
        a_matrix = ca.mtimes(ca.diag(p["c1"] * ca.fabs(e_dot) ** (ratio - 1)), inverse)
        w = ca.mtimes(a_matrix.T, surface)
        frobenius_squared = ca.sumsqr(a_matrix)
        if n == 2:
            determinant = ca.det(a_matrix)
            norm_a = ca.sqrt((frobenius_squared + ca.sqrt(ca.fmax(frobenius_squared**2 - 4 * determinant**2, 0))) / 2)
        else:
            norm_a = ca.sqrt(frobenius_squared)
        w_squared = ca.sumsqr(w)
        u2 = ca.if_else(
            w_squared > 0, -p["gamma"] * w * ca.norm_2(surface) * norm_a / ca.fmax(w_squared, 1e-300), ca.SX.zeros(n, 1)
        )
        return tau0 + u1 + u2, surface
