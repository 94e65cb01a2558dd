"""The fuzzy system of eq. 6: Gaussian sets, product inference, centre-average defuzzification.

``Ω(x | ŵ) = ŵᵀ ξ(x)`` with normalized basis functions
``ξ_j(x) = Π_i μ_{A_i^j}(x_i) / Σ_j Π_i μ_{A_i^j}(x_i)`` and ``μ(x) = exp(−((x − c)/b)²)``.

The normalization is computed with each input's largest membership factored out (the
log-sum-exp shift): ``μ̃_is = exp(−(d_is − min_s d_is))`` with ``d_is = ((x_i − c_is)/b_i)²``.
The factor ``exp(−min_s d_is)`` is common to every rule's product, so it cancels in the ratio and
ξ is the same function (to rounding) where the plain form is representable; but some rule now
always fires with μ̃ = 1, so the denominator is ≥ 1 and a state far outside every set gives the
edge rules' ξ, finite, where the plain form underflows to 0/0 = NaN.

The rules are every combination of the inputs' sets, so the denominator is a product of sums,
``Σ_j Π_i μ̃_{i,s_j} = Π_i Σ_s μ̃_is``, and ξ is the Kronecker product of the per-input normalized
memberships ``μ̃_is / Σ_s μ̃_is``; its squared norm ``‖ξ‖²`` is the product of theirs.

Two rule bases (docs/method.md §2):

* ``full-state``: the paper's, over x = (q, q̇) with every combination of sets, ``S^(2n)`` rules
  shared by all joints (81 for the paper's arm with S = 3, D12);
* ``per-joint``: one fuzzy system per joint over its own ``(q_i, q̇_i)``, ``S²`` rules each, so the
  size grows linearly with n. The default above 2 DOF.

Both are returned as a basis matrix ``Ξ(x) ∈ R^{R×n}`` whose column i feeds joint i, so
``Ω_i = ŵ_iᵀ Ξ[:, i]`` and the adaptation (eq. 12, D9) is ``Ŵ̇ = η Ξ diag(ς)`` in both cases.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import FdoPinError
from ..model.robot import COORDINATE_BOUND
from .parameters import Parameter

RULE_BASES = ("full-state", "per-joint")
MAX_RULES = 10_000
MIN_POSITION_HALF_SPAN_RAD = 0.1
MIN_VELOCITY_SPAN_RAD_S = 0.1
WIDTH_LOW = 1e-6  # rad or rad/s: the narrowest set width (((x − c)/b)² stays finite for |x − c| ≤ 2e8)


def default_rule_base(dof: int) -> str:
    """The paper's full-state rule base for up to 2 joints, per-joint above (docs/method.md §2)."""
    return "full-state" if dof <= 2 else "per-joint"


@dataclass(frozen=True)
class RuleBase:
    """Rule-base structure: which inputs feed which joint, with ``sets`` Gaussian sets per input."""

    kind: str
    dof: int
    sets: int = 3

    def __post_init__(self) -> None:
        if self.kind not in RULE_BASES:
            raise FdoPinError(self.kind, f"unknown rule base; choose from {', '.join(RULE_BASES)}")
        if self.rules > MAX_RULES:
            raise FdoPinError(
                self.kind,
                f"{self.sets}^{2 * self.dof} = {self.rules} rules for {self.dof} joints; use the per-joint rule base",
            )

    @property
    def rules(self) -> int:
        """Rules per joint's fuzzy system (rows of Ξ)."""
        inputs = 2 * self.dof if self.kind == "full-state" else 2
        return self.sets**inputs

    def parameters(self) -> tuple[Parameter, ...]:
        """Centres and widths of the sets for inputs ordered (q_1..q_n, q̇_1..q̇_n)."""
        inputs = 2 * self.dof
        return (
            Parameter("fuzzy_centres", "rad | rad/s", "set centres, input-major (q then q̇)", size=inputs * self.sets,
                      constraint="any", bounds=(-COORDINATE_BOUND, COORDINATE_BOUND)),
            Parameter("fuzzy_widths", "rad | rad/s", "Gaussian width b per input (q then q̇)", size=inputs,
                      bounds=(WIDTH_LOW, COORDINATE_BOUND)),
        )

    def basis(self, q: ca.SX, v: ca.SX, centres: ca.SX, widths: ca.SX) -> ca.SX:
        """``Ξ(x)`` (R×n), columns normalized to sum to one (eq. 6)."""
        return self.basis_and_squared_norms(q, v, centres, widths)[0]

    def basis_and_squared_norms(self, q: ca.SX, v: ca.SX, centres: ca.SX, widths: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(Ξ(x), ‖ξ_i‖²)``: the basis (R×n) and the squared norm of each column (1×n), each the
        product over the column's inputs (module docstring)."""
        x = ca.vertcat(q, v)
        memberships = [_normalized_memberships(x[i], centres[i * self.sets : (i + 1) * self.sets], widths[i])
                       for i in range(2 * self.dof)]
        if self.kind == "full-state":
            column, squared_norm = _product(memberships)
            return ca.repmat(column, 1, self.dof), ca.repmat(squared_norm, 1, self.dof)
        columns = [_product([memberships[i], memberships[self.dof + i]]) for i in range(self.dof)]
        return ca.horzcat(*[column for column, _ in columns]), ca.horzcat(*[norm for _, norm in columns])


def _normalized_memberships(x: ca.SX, centres: ca.SX, width: ca.SX) -> ca.SX:
    """``μ̃_s / Σ_s μ̃_s`` with ``μ̃_s = exp(−(d_s − min_s d_s))``, ``d_s = ((x − c_s)/b)²``: the input's
    Gaussian memberships divided by the largest of them, so the best-matching set is exactly 1
    however far x is from every set (the sum is ≥ 1), then normalized."""
    distances = ((x - centres) / width) ** 2
    shifted = ca.exp(ca.mmin(distances) - distances)
    return shifted / ca.sum1(shifted)


def _product(memberships: list[ca.SX]) -> tuple[ca.SX, ca.SX]:
    """Product inference over every combination of the normalized sets (the latest input varies
    fastest), and the squared norm of the result, ``Π_i ‖μ_i‖²``."""
    firing, squared_norm = ca.SX.ones(1, 1), ca.SX.ones(1, 1)
    for membership in memberships:
        firing = ca.vec(ca.mtimes(membership, firing.T))  # Kronecker product
        squared_norm = squared_norm * ca.sumsqr(membership)
    return firing, squared_norm


def default_sets(
    position_low: np.ndarray, position_high: np.ndarray, speed_max: np.ndarray, sets: int = 3
) -> dict[str, np.ndarray]:
    """Centres and widths following each joint's range (D12 scaled; docs/method.md §2).

    Position sets are spread evenly from the low to the high end of the range the joint will visit,
    velocity sets from −v_max to +v_max; widths are 0.8 × the spacing between centres. A range of
    ±1 rad and 0.63 rad/s with 3 sets gives D12's centres (−1, 0, 1 rad; ±0.63 rad/s) and widths
    (0.8 rad, 0.5 rad/s); the design point never asks for speeds below π rad/s
    (:data:`fdo_pin.control.design.SPEED_SPAN_RAD_S`), so the paper's arm takes D12's sets from its sidecar.
    """
    middle = 0.5 * (position_low + position_high)
    half_span = np.maximum(0.5 * (position_high - position_low), MIN_POSITION_HALF_SPAN_RAD)
    speed = np.maximum(speed_max, MIN_VELOCITY_SPAN_RAD_S)
    unit = np.linspace(-1.0, 1.0, sets)
    spacing = 2.0 / (sets - 1)
    position_centres = middle[:, None] + half_span[:, None] * unit[None, :]
    velocity_centres = speed[:, None] * unit[None, :]
    return {
        "fuzzy_centres": np.concatenate([position_centres.reshape(-1), velocity_centres.reshape(-1)]),
        "fuzzy_widths": np.concatenate([0.8 * spacing * half_span, 0.8 * spacing * speed]),
    }
