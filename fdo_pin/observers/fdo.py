"""Fuzzy disturbance observer (FDO), eqs. 7, 8 and 12 with D8–D12.

State ``(μ, Ŵ)``, with ``ς = q̇ − μ`` and ``Ω = Ŵᵀ Ξ(x)`` (joint-wise, see :mod:`fdo_pin.fuzzy`):

* (7), D8:  ``μ̇ = σ ς + f(x) + b(x) u + Ω``, so that (8) ``ς̇ = −σ ς + T_d − Ω``;
* (12), D9: ``Ŵ̇ = η Ξ(x) diag(ς)`` (plus sign: cancels the w̃ cross-term of V̇ in (13));
* D10: after every step each column ŵ_i is rescaled onto ``‖ŵ_i‖ ≤ m_w,i`` (the set M_w of (9)).

Discretization at the control period h (forward Euler, in this order): the weights take the newest
innovation first, ``Ŵ_{k+1} = Ŵ_k + h η Ξ(x_k) diag(ς_k)``, the estimate is ``Ω_k = Ŵ_{k+1}ᵀ Ξ(x_k)``,
and ``μ_{k+1} = μ_k + h (σ ς_k + f0 + b0 u_k + Ω_k)``.

Initial state ``μ(0) = q̇(0)`` (so ς(0) = 0) and ``Ŵ(0) = 0`` (D12). Units: σ in s⁻¹, η in
s⁻³·rad⁻¹ (so that η ς ξ is rad/s³), Ŵ and Ω in rad/s².
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..fuzzy import RuleBase, default_sets
from ..parameters import Parameter
from .base import ObserverInputs


@dataclass(frozen=True)
class FuzzyDisturbanceObserver:
    rule_base: RuleBase
    name: str = "fdo"

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("sigma", "1/s", "observer gain σ of eq. 7 (the paper's r = 250, D23)", per_joint=True),
            Parameter("eta", "rad⁻¹·s⁻³", "adaptation gain η of eq. 12", per_joint=True),
            Parameter("weight_bound", "rad/s²", "m_w: projection radius of each ŵ_i (D10)", per_joint=True),
            *self.rule_base.parameters(),
        )

    def state_size(self, dof: int) -> int:
        return dof + self.rule_base.rules * dof

    def default_values(self, design) -> dict[str, np.ndarray]:
        """Gains sized to the control period h: σ = 0.5/h, η = 1/h² (500 s⁻¹ and 10⁶ at 1 kHz).

        For slowly varying ξ the observer is ``Ω/T_d = ω²/(s² + σ s + ω²)``, ``ω² = η‖ξ‖²``
        (equations.md §2); with 3 sets per input ‖ξ‖² ≤ 0.29 per joint, so ωh ≤ 0.54 and the
        forward-Euler loop keeps its eigenvalues inside the unit circle (|1 + hλ| ≤ 0.9).
        The sets follow the reference's range, and m_w is large enough for ŵ to express the
        largest acceleration the actuators can cause (the paper's m_w = 100 would clip a light
        wrist's estimate). The paper's arm uses the paper's σ = 250, η = 2·10⁵ from its sidecar.
        """
        n, h = design.dof, design.control_period
        finite_effort = np.where(np.isfinite(design.effort_limit), design.effort_limit, 1e3)
        bound = np.maximum(100.0, 2.0 * finite_effort / design.inertia_scale * np.sqrt(self.rule_base.rules))
        return {
            "sigma": np.full(n, 0.5 / h),
            "eta": np.full(n, 1.0 / h**2),
            "weight_bound": bound,
            **default_sets(design.position_low, design.position_high, design.speed_max, self.rule_base.sets),
        }

    def initial_state(self, v0: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
        return ca.vertcat(v0, ca.SX.zeros(self.rule_base.rules * v0.numel(), 1))  # μ(0) = q̇(0), Ŵ(0) = 0

    def _split(self, state: ca.SX, dof: int) -> tuple[ca.SX, ca.SX]:
        return state[:dof], ca.reshape(state[dof:], self.rule_base.rules, dof)

    def _basis(self, inputs: ObserverInputs) -> ca.SX:
        return self.rule_base.basis(inputs.q, inputs.v, inputs.p["fuzzy_centres"], inputs.p["fuzzy_widths"])

    def _updated_weights(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """``(μ, ς, Ξ, Ŵ_{k+1})``: eq. 12 advanced with the newest innovation ς_k = q̇_k − μ_k (D9),
        then projected onto ‖ŵ_i‖ ≤ m_w,i (D10)."""
        dof = inputs.q.numel()
        mu, weights = self._split(state, dof)
        basis = self._basis(inputs)
        varsigma = inputs.v - mu  # ς = x2 − μ
        rate = basis * ca.repmat((inputs.p["eta"] * varsigma).T, basis.size1(), 1)  # η ξ ςᵀ, column-wise
        weights_next = weights + inputs.dt * rate
        norms = ca.sqrt(ca.sum1(weights_next**2)).T
        scale = ca.fmin(1, inputs.p["weight_bound"] / ca.fmax(norms, 1e-300))
        return mu, varsigma, basis, weights_next * ca.repmat(scale.T, basis.size1(), 1)

    def estimate(self, state: ca.SX, inputs: ObserverInputs) -> ca.SX:
        """``Ω_k = Ŵ_{k+1}ᵀ ξ(x_k)`` (eq. 6): the weights already include the sample just measured,
        which removes one sample of delay from the forward-Euler discretization."""
        _, _, basis, weights = self._updated_weights(state, inputs)
        return ca.sum1(weights * basis).T

    def step(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, ca.SX]:
        mu, varsigma, basis, weights_next = self._updated_weights(state, inputs)
        omega = ca.sum1(weights_next * basis).T
        p, dt = inputs.p, inputs.dt
        mu_next = mu + dt * (p["sigma"] * varsigma + inputs.nominal_acceleration + omega)  # eq. 7, D8
        return ca.vertcat(mu_next, ca.vec(weights_next)), ca.sqrt(ca.sum1(weights_next**2)).T
