"""Fuzzy disturbance observer (FDO), eqs. 7, 8 and 12 with D8–D12.

State ``(μ, Ŵ)``, with ``ς = q̇ − μ`` and ``Ω = Ŵᵀ Ξ(x)`` (joint-wise, see :mod:`fdo_pin.control.fuzzy`),
Ξ evaluated on the measured state x = (q, q̇) as eq. 6 prints it, or on the reference
x_d = (q_ref, q̇_ref) (``basis_on_reference = 1``, the default; the paper's gains set 0):
the regressor on the desired trajectory, as in Sadegh & Horowitz's desired compensation adaptation
law. When the arm tracks, x ≈ x_d and the estimate is the same; but Ω(x) also feeds the measured
velocity back through ∂Ω/∂q̇ = Ŵᵀ∂Ξ/∂q̇, which destabilized SO-100's 20 g gripper (6 of 60 random
runs of ``fdo-pin sweep so100`` diverged, none with Ξ(x_d)):

* (7), D8:  ``μ̇ = σ ς + f(x) + b(x) u + Ω``, so that (8) ``ς̇ = −σ ς + T_d − Ω``;
* (12), D9: ``Ŵ̇ = η Ξ(x) diag(ς)`` (plus sign: cancels the w̃ cross-term of V̇ in (13)); with
  ``normalized_adaptation = 1`` (the default on the ideal drive) each column's rate is divided by
  ``‖ξ_i‖²``, ``ŵ̇_i = η ξ_i ς_i / ‖ξ_i‖²``, the normalized gradient: the same positive scalar gain on
  every component, so the sign argument of (13) is unchanged, and the estimate moves at the rate
  ``dΩ_i/dt = η ς_i`` wherever the state lies in the sets (``‖ξ_i‖² ≥ 1/R > 0``: ξ ≥ 0 sums to one);
* D10: after every step each column ŵ_i is rescaled onto ``‖ŵ_i‖ ≤ m_w,i`` (the set M_w of (9)).

Discretization at the control period h (forward Euler, in this order): the weights take the newest
innovation first, ``Ŵ_{k+1} = Ŵ_k + h η Ξ(x_k) diag(ς_k)`` (each column divided by ``‖ξ_i‖²`` when
normalized), the estimate is ``Ω_k = Ŵ_{k+1}ᵀ Ξ(x_k)``,
and ``μ_{k+1} = μ_k + h (σ ς_k + f0 + b0 u_k + Ω_k)``.

Stability of that discrete loop (per joint, ξ frozen, the plant's ``q̇`` advancing by Euler too):
with ``x = hσ`` and ``y = h² η ‖ξ‖²`` (``y = h² η`` normalized) the error ``(ς, ŵᵀξ)`` has the
characteristic polynomial ``λ² − (2 − x − y) λ + (1 − x)``, stable (Jury) iff ``0 < x < 2`` and
``0 < y < 4 − 2x``. Since ξ ≥ 0 sums to one, ``‖ξ‖² ≤ 1`` for every state, however far outside the
sets (where ξ concentrates on one rule and ‖ξ‖² → 1), so ``h² η < 4 − 2hσ`` makes the observer
stable everywhere, normalized or not; unnormalized, the middle of the sets (‖ξ‖² ≈ 0.1–0.3) runs
the loop at a third of the y its gains were sized for. :meth:`FuzzyDisturbanceObserver.validate`
refuses ``hσ ≥ 2`` (unstable for every ξ) and warns when only ``‖ξ‖² < (4 − 2hσ)/(h²η)`` is stable: near the middle of the sets ‖ξ‖² is
0.1–0.3, so such gains work until the state leaves the sets (the paper's η = 2·10⁵ at a 4 ms
period: stable for ‖ξ‖² < 0.62).

Initial state ``μ(0) = q̇(0)`` (so ς(0) = 0) and ``Ŵ(0) = 0`` (D12). Units: σ in s⁻¹, η in s⁻²
(so that η ς ξ is rad/s³), Ŵ and Ω in rad/s².
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import casadi as ca
import numpy as np

from ...errors import FdoPinError
from ...signals import Signal
from ..controllers.base import (
    ACCELERATION_BOUND_RAD_S2,
    RATE_BOUND_1_S,
    RATE_SQUARED_BOUND,
)
from ..fuzzy import RuleBase, default_rule_base, default_sets
from ..parameters import Parameter
from .base import OMEGA, Observer, ObserverInputs, StateBlock

SIGMA_TIMES_PERIOD = 0.5  # default σh
ETA_TIMES_PERIOD_SQUARED = 1.0  # default h_o²η on a real drive, eq. 12 as printed (y = ‖ξ‖² ≤ 1)
NORMALIZED_ETA_TIMES_PERIOD_SQUARED = 0.6  # default h²η on the ideal drive, normalized: y = 0.6 in every state
WEIGHT_NORM = Signal("weight_norm", "rad/s²", "observer weight norm ‖ŵ_i‖ (D10 bounds it by m_w)", "‖ŵ‖",
                     "weight_norm")


class FuzzyDisturbanceObserver(Observer):
    diagnostics = (OMEGA, WEIGHT_NORM)

    def __init__(self, rule_base: RuleBase) -> None:
        self.rule_base = rule_base

    @classmethod
    def for_robot(cls, dof: int, rule_base: str | None = None) -> FuzzyDisturbanceObserver:
        """The paper's full-state rule base up to 2 joints, per-joint above (docs/method.md §2)."""
        return cls(RuleBase(rule_base or default_rule_base(dof), dof))

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (
            Parameter("sigma", "1/s", "observer gain σ of eq. 7 (the paper's r = 250, D23)", per_joint=True,
                      bounds=(0.0, RATE_BOUND_1_S)),
            Parameter("eta", "1/s²", "adaptation gain η of eq. 12", per_joint=True, bounds=(0.0, RATE_SQUARED_BOUND)),
            Parameter("weight_bound", "rad/s²", "m_w: projection radius of each ŵ_i (D10)", per_joint=True,
                      bounds=(0.0, ACCELERATION_BOUND_RAD_S2)),
            Parameter("basis_on_reference", "-", "1: Ξ(q_ref, q̇_ref); 0: Ξ(q, q̇) as eq. 6", constraint="flag"),
            Parameter("normalized_adaptation", "-", "1: Ŵ̇ = η Ξ diag(ς)/‖ξ_i‖²; 0: eq. 12 as printed",
                      constraint="flag"),
            *self.rule_base.parameters(),
        )

    def state_blocks(self) -> tuple[StateBlock, ...]:
        kind, rules = self.rule_base.kind, self.rule_base.rules
        return (StateBlock("mu", 1, "rad/s", "FDO state μ (eq. 7)"),
                StateBlock("weights", rules, "rad/s²",
                           f"Ŵ, column-major, one column per joint ({kind} rule base, {rules} rules)"))

    def default_values(self, design) -> dict[str, np.ndarray]:
        """Gains sized to the design's observer period h (the control period on the ideal drive,
        longer on a late drive: :mod:`fdo_pin.control.design`): σ = 0.5/h, and on the ideal drive
        η = 0.6/h² with the rate normalized (500 s⁻¹ and 6·10⁵ s⁻² at 1 kHz), on any other (a
        ``[hardware]`` table: latency, lags, quantization or torque noise) η = 1/h² and eq. 12 as printed.

        With x = hσ = 0.5 the discrete loop (module docstring) has the poles of
        ``λ² − (1.5 − y) λ + 0.5``, complex at |λ| = √0.5 = 0.71 per sample for y > 0.086, with a
        positive real part (the estimate's error does not alternate in sign) for y < 1.5.
        Normalized, y = h²η = 0.6 in every state (poles 0.45 ± 0.55j); as printed, y = h²η‖ξ‖² is
        about 0.29 in the middle of the per-joint sets, and the estimate lags a disturbance that
        changes within tens of milliseconds. xArm7's wrist (1.4·10⁻⁴ kg·m²) under a declared Coulomb
        friction eight times the true one (random seed 0): where the reference comes to rest the
        fed-forward friction falls by 6400 rad/s² in about 30 ms, the estimate as printed (η = 1.5/h²)
        lags it by about 5 ms, the joint breaks away from its true 0.12 N·m of friction and hunts,
        5.6 mrad; normalized, 3.6 mrad at y = 0.6 and 2.0 at y = 1. y is bounded by the noise the
        faster estimate passes: under the check battery's ``sensor-noise`` task Baxter's wrist
        left_w2 has an HF torque of 4.9 % of its limit as printed, 6.7 % at y = 0.6 and 11.3 % at
        y = 1, over the 10 % chatter bound.
        On a real drive the analysis leaves the lags and noise out, and eq. 12 as printed with
        h_o²η = 1 keeps the design's small-gain margin (0.3 N·m of torque ripple half a sample late,
        ``benchmarks/hardware.py`` profile e: kinova, z1 and Baxter's ``stress``/``paper`` chatter at
        11–12 % of a joint's limit at h²η = 1.5, within 10 % at 1; Talos's ``stress`` one sample late,
        a differenced 17-bit encoder, 200 Hz filter, 300 Hz current loop: the wrist's HF torque 9.6 %
        of its limit at 1, 14 % at 1.5; on the paper's platform, 3 ms late at a 3 ms period,
        FDO-NTSMC's HF torque 58 % above NTSMC's at 1, 91 % at 1.5).

        The sets span the operating range, and m_w = max(100, 2√R × the joint's acceleration authority) rad/s², so that ŵ can
        express the largest acceleration the actuators (or a disturbance as large) can cause
        anywhere in the range, coupling included (|Ω_i| ≤ ‖ŵ_i‖ since ‖ξ‖ ≤ 1; the paper's
        m_w = 100 would clip a light wrist's estimate). The paper's arm uses the paper's σ = 250,
        η = 2·10⁵, m_w = 100 and eq. 12 as printed from its sidecar.
        """
        n, h = design.dof, design.observer_period
        real_drive = bool(design.drive)  # any drive but the ideal one: its latency, lags or noise are outside the analysis
        bound = np.maximum(100.0, 2.0 * design.acceleration_authority * np.sqrt(self.rule_base.rules))
        return {
            "sigma": np.full(n, SIGMA_TIMES_PERIOD / h),
            "eta": np.full(n, (ETA_TIMES_PERIOD_SQUARED if real_drive else NORMALIZED_ETA_TIMES_PERIOD_SQUARED) / h**2),
            "weight_bound": bound,
            "basis_on_reference": np.array([1.0]),
            "normalized_adaptation": np.array([0.0 if real_drive else 1.0]),
            **default_sets(design.position_low, design.position_high, design.speed_max, self.rule_base.sets),
        }

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        """Refuse σ with hσ ≥ 2, and η with h²η ≥ 4 − 2hσ when the rate is normalized (y = h²η in every
        state); warn when eq. 12 as printed is stable only near the sets (module docstring)."""
        h = values["control_period"][0]
        x, y = h * values["sigma"], h**2 * values["eta"]
        if np.any(x >= 2):
            raise FdoPinError(source, f"sigma = {values['sigma'].tolist()} makes the FDO unstable at the control "
                              f"period {h:g} s (it needs h·sigma < 2)")
        if np.any(y >= 4 - 2 * x):
            if values["normalized_adaptation"][0] == 1:
                raise FdoPinError(source, f"eta = {values['eta'].tolist()} makes the FDO with normalized_adaptation "
                                  f"= 1 unstable at the control period {h:g} s (it needs h²·eta < 4 − 2·h·sigma)")
            stable = float(np.min((4 - 2 * x) / y))
            warnings.warn(f"{source}: eta = {values['eta'].tolist()} at the control period {h:g} s keeps the FDO "
                          f"stable only while ‖ξ‖² < {stable:.2g}, i.e. near the fuzzy sets (stable everywhere needs "
                          "h²·eta < 4 − 2·h·sigma)", stacklevel=2)

    def initial_state(self, v0: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
        return ca.vertcat(v0, ca.SX.zeros(self.rule_base.rules * v0.numel(), 1))  # μ(0) = q̇(0), Ŵ(0) = 0

    def _split(self, state: ca.SX, dof: int) -> tuple[ca.SX, ca.SX]:
        return state[:dof], ca.reshape(state[dof:], self.rule_base.rules, dof)

    def _updated_weights(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        """``(μ, ς, Ξ, Ŵ_{k+1}, ‖ŵ_i,k+1‖)``: eq. 12 advanced with the newest innovation ς_k = q̇_k − μ_k
        (D9), ``ŵ_i + (h η_i ς_i / ‖ξ_i‖²) ξ_i``, then projected onto ‖ŵ_i‖ ≤ m_w,i (D10) by the scale
        ``min(1, m_w,i / ‖ŵ_i‖)``, which also scales the norm."""
        dof = inputs.q.numel()
        mu, weights = self._split(state, dof)
        on_reference = inputs.p["basis_on_reference"] > 0
        basis, squared_norms = self.rule_base.basis_and_squared_norms(
            ca.if_else(on_reference, inputs.q_ref, inputs.q), ca.if_else(on_reference, inputs.v_ref, inputs.v),
            inputs.p["fuzzy_centres"], inputs.p["fuzzy_widths"])
        varsigma = inputs.v - mu  # ς = x2 − μ
        rules = basis.size1()
        # ‖ξ_i‖² ≥ 1/R (ξ ≥ 0 sums to one), so the normalized rate is finite in every state
        energy = ca.if_else(inputs.p["normalized_adaptation"] > 0, ca.fmax(squared_norms, 1 / rules), 1)  # 1 × n
        step = inputs.dt * (inputs.p["eta"] * varsigma).T / energy  # h η ς (/‖ξ‖²) per column, 1 × n
        weights_next = weights + basis * ca.repmat(step, rules, 1)
        norms = ca.sqrt(ca.sum1(weights_next**2)).T
        scale = ca.fmin(1, inputs.p["weight_bound"] / ca.fmax(norms, 1e-300))
        return mu, varsigma, basis, weights_next * ca.repmat(scale.T, rules, 1), norms * scale

    def estimate(self, state: ca.SX, inputs: ObserverInputs) -> ca.SX:
        """``Ω_k = Ŵ_{k+1}ᵀ ξ(x_k)`` (eq. 6): the weights already include the sample just measured,
        which removes one sample of delay from the forward-Euler discretization."""
        _, _, basis, weights, _ = self._updated_weights(state, inputs)
        return ca.sum1(weights * basis).T

    def step(self, state: ca.SX, inputs: ObserverInputs) -> tuple[ca.SX, dict[str, ca.SX]]:
        mu, varsigma, basis, weights_next, weight_norms = self._updated_weights(state, inputs)
        omega = ca.sum1(weights_next * basis).T
        p, dt = inputs.p, inputs.dt
        mu_next = mu + dt * (p["sigma"] * varsigma + inputs.nominal_acceleration + omega)  # eq. 7, D8
        return ca.vertcat(mu_next, ca.vec(weights_next)), {WEIGHT_NORM.name: weight_norms}

    def finiteness_witness(self, state_next: ca.SX, signals: dict[str, ca.SX]) -> ca.SX:
        """``(μ_{k+1}, ‖ŵ_i,k+1‖)``: column i of Ŵ_{k+1} is ``ŵ_i s_i`` with ``ŵ_i`` the unprojected column and
        ``s_i = min(1, m_w,i / max(‖ŵ_i‖, 1e-300))``; a NaN in ``ŵ_i`` makes ‖ŵ_i‖ NaN (s_i = 1: the column keeps it),
        an Inf makes it Inf (s_i = 0: Inf · 0 = NaN), and ‖ŵ_i‖ s_i is NaN either way. The norm cannot
        overflow while the column is finite: for accepted inputs each entry is at most
        STATE_BOUND + h η |ς| R ≤ 1e15 + 1 s · 4e12 s⁻² · 1.1e15 rad/s · 1e4 < 1e32 rad/s²."""
        return ca.vertcat(state_next[: signals[WEIGHT_NORM.name].numel()], signals[WEIGHT_NORM.name])
