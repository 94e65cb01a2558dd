"""The controller contract and the one mechanism that turns a law plus an observer into a step.

A controller is a pure discrete-time step, one CasADi Function::

    step(q, v, q_ref, v_ref, a_ref, state, params) -> (tau, state_next, diagnostics, status)

* ``tau`` (N·m) is the saturated torque to apply, held for one control period;
* ``state`` is the observer's state (empty without an observer);
* ``params`` packs every gain (:mod:`fdo_pin.parameters`), so gains change without new code;
* ``diagnostics`` stacks the controller's :attr:`Controller.diagnostics`, n values each (today
  ``[s; Ω; τ_command; ‖ŵ‖]``: the sliding surface, NaN for laws without one, the disturbance
  estimate in rad/s², the unsaturated torque and the weight norms);
* ``status`` is :data:`STATUS_OK`, or :data:`STATUS_BAD_INPUT` when q, q̇, a reference or the state
  holds a NaN or ±Inf (or a parameter is NaN), or :data:`STATUS_BAD_COMMAND` when the command came
  out non-finite. On either error ``tau`` is the safe torque **zero** and ``state_next = state``:
  nothing non-finite becomes a torque or poisons the observer. Zero, not the last good torque,
  because the step keeps no memory of it and a fault means the caller must stop the arm anyway
  (brakes or a safe stop); a stale torque held by a step that no longer sees the arm is not safe.

Every law computes its torque from the nominal ``M0, C0 q̇ + G0`` of the robot; an observer's
estimate enters as ``−M0 Ω`` (eq. 22 torque form, D20, D22), and the observer then advances
with the applied (saturated) torque: ``f0 + b0 u = M0⁻¹(u − C0 q̇ − G0)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from ..dynamics import TreeModel, crba, rnea, tree_solve
from ..observers import Observer, ObserverInputs
from ..parameters import Parameter, ParameterLayout

STEP_INPUTS = ("q", "v", "q_ref", "v_ref", "a_ref", "state", "params")
STEP_OUTPUTS = ("tau", "state_next", "diagnostics", "status")
STATUS_OK, STATUS_BAD_INPUT, STATUS_BAD_COMMAND = 0, 1, 2
STATUS_TEXT = {
    STATUS_OK: "ok",
    STATUS_BAD_INPUT: "a measured state, reference or controller state is not finite (or a parameter is NaN)",
    STATUS_BAD_COMMAND: "the torque command is not finite",
}


@dataclass(frozen=True)
class Signal:
    """A per-joint signal a controller publishes at every sample (n values)."""

    name: str
    unit: str
    doc: str


DIAGNOSTICS = (
    Signal("s", "rad", "sliding surface (NaN for laws without one)"),
    Signal("omega", "rad/s²", "disturbance estimate Ω (zero without an observer)"),
    Signal("tau_command", "N·m", "torque command before saturation"),
    Signal("weight_norm", "rad/s²", "observer weight norm ‖ŵ_i‖ (zero without weights)"),
)

COMMON_PARAMETERS = (
    Parameter("control_period", "s", "sample time h of the discrete step (observers integrate over it)"),
    Parameter("effort_limit", "N·m", "actuator limit |τ_i| ≤ τ_max,i (D19); inf for none", per_joint=True,
              constraint="limit"),
)


@dataclass(frozen=True)
class DesignPoint:
    """What default gains are derived from: the robot near where it will run."""

    dof: int
    inertia_scale: np.ndarray  # M0_ii at the reference's start, kg·m² (kg)
    effort_limit: np.ndarray  # N·m, inf where the URDF gives none
    control_period: float  # s
    position_low: np.ndarray  # range the reference visits, rad
    position_high: np.ndarray
    speed_max: np.ndarray  # largest |q̇_ref|, rad/s


@dataclass(frozen=True)
class LawInputs:
    """What a control law sees at one sample (SX, per joint; e = q − q_ref)."""

    q: ca.SX
    v: ca.SX
    q_ref: ca.SX
    v_ref: ca.SX
    a_ref: ca.SX
    e: ca.SX
    e_dot: ca.SX
    mass_matrix: ca.SX  # M0(q), kg·m²
    nonlinear_effects: ca.SX  # C0(q, q̇) q̇ + G0(q), N·m
    gravity: ca.SX  # G0(q), N·m
    tree: TreeModel
    p: dict[str, ca.SX]


class Law(Protocol):
    """A control law: its parameters, their defaults, and its torque."""

    name: str

    def parameters(self, dof: int) -> tuple[Parameter, ...]: ...

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]: ...

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        """Cross-parameter checks beyond each parameter's own constraint."""
        ...

    def torque(self, inputs: LawInputs) -> tuple[ca.SX, ca.SX | None]:
        """``(τ without observer compensation, sliding surface s or None)``."""
        ...


def saturate(x: ca.SX, limit: ca.SX) -> ca.SX:
    """Element-wise clip of ``x`` to ``[−limit, limit]``."""
    return ca.fmin(ca.fmax(x, -limit), limit)


def all_finite(x: ca.SX) -> ca.SX:
    """1 if every entry of ``x`` is finite, else 0 (a NaN or ±Inf anywhere).

    ``Σ 2⁻¹⁰⁰⁰ |x_i|`` is NaN or Inf exactly when some entry is (the scale keeps finite sums from
    overflowing), and ``< inf`` is false for both. CasADi folds ``x == x`` to 1, so a direct NaN
    test would vanish from the graph; this one survives into the generated C (tested there).
    """
    if x.numel() == 0:
        return ca.SX(1)
    return ca.sum1(ca.fabs(ca.vec(x)) * 2.0**-1000) < np.inf


def not_nan(x: ca.SX) -> ca.SX:
    """1 if no entry of ``x`` is NaN (±Inf allowed: an unlimited effort is +inf)."""
    if x.numel() == 0:
        return ca.SX(1)
    return ca.sum1(ca.fabs(ca.vec(x)) <= np.inf) == x.numel()  # every comparison with NaN is false


def signed_power(x: ca.SX, exponent: ca.SX) -> ca.SX:
    """``x^[a] = sgn(x) |x|^a`` (equations.md notation)."""
    return ca.sign(x) * ca.fabs(x) ** exponent


@dataclass(frozen=True)
class Controller:
    """A built controller for one robot: its step Function and parameter layout."""

    name: str
    law: Law
    observer: Observer | None
    dof: int
    layout: ParameterLayout
    state_size: int
    step: ca.Function
    initial: ca.Function  # (v0, params) -> state at t = 0
    diagnostics: tuple[Signal, ...] = DIAGNOSTICS  # the blocks of the step's diagnostics output, in order

    def check(self, values: Mapping[str, object], source: object) -> dict[str, np.ndarray]:
        """Validate a full set of parameter values (CLI/TOML edge)."""
        checked = self.layout.check(values, source)
        self.law.validate(checked, source)
        return checked

    def initial_state(self, v0: np.ndarray, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """Observer state at t = 0 for measured velocity ``v0`` (empty without an observer)."""
        return np.asarray(self.initial(v0, self.layout.pack(values))).reshape(-1)

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        values = {"control_period": np.array([design.control_period]), "effort_limit": design.effort_limit.copy()}
        values.update(self.law.default_values(design))
        if self.observer is not None:
            values.update(self.observer.default_values(design))
        return values


def build_step(
    name: str, tree: TreeModel, law: Law, observer: Observer | None, function_name: str | None = None
) -> Controller:
    """Compose ``law`` and ``observer`` into the step Function for ``tree``'s nominal model.

    ``function_name`` names the CasADi Function (and so the generated C symbol); default: ``name``
    with ``-`` replaced by ``_``.
    """
    n = tree.dof
    observer_parameters = observer.parameters(n) if observer is not None else ()
    layout = ParameterLayout(COMMON_PARAMETERS + law.parameters(n) + observer_parameters, n)
    state_size = observer.state_size(n) if observer is not None else 0
    q, v, q_ref, v_ref, a_ref = (ca.SX.sym(label, n) for label in STEP_INPUTS[:5])
    state, params = ca.SX.sym("state", state_size), ca.SX.sym("params", layout.size)
    p = layout.symbols(params)

    mass_matrix = crba(tree, q)
    zeros = ca.SX.zeros(n, 1)
    gravity = rnea(tree, q, zeros, zeros)
    nonlinear_effects = rnea(tree, q, v, zeros)
    law_inputs = LawInputs(q, v, q_ref, v_ref, a_ref, q - q_ref, v - v_ref, mass_matrix, nonlinear_effects,
                           gravity, tree, p)
    tau_law, surface = law.torque(law_inputs)

    dt = p["control_period"]
    if observer is None:
        omega, state_next, weight_norms = zeros, state, zeros
        tau_command = tau_law
        tau = saturate(tau_command, p["effort_limit"])
    else:
        estimate_inputs = ObserverInputs(q, v, zeros, dt, p)
        omega = observer.estimate(state, estimate_inputs)
        tau_command = tau_law - ca.mtimes(mass_matrix, omega)
        tau = saturate(tau_command, p["effort_limit"])
        nominal_acceleration = tree_solve(tree, mass_matrix, tau - nonlinear_effects)  # f0 + b0 u (eq. 4)
        state_next, weight_norms = observer.step(state, ObserverInputs(q, v, nominal_acceleration, dt, p))
    inputs_ok = ca.logic_and(all_finite(ca.vertcat(q, v, q_ref, v_ref, a_ref, state)), not_nan(params))
    status = ca.if_else(inputs_ok, ca.if_else(all_finite(tau_command), STATUS_OK, STATUS_BAD_COMMAND),
                        STATUS_BAD_INPUT)
    ok = status == STATUS_OK
    tau = ca.if_else(ok, tau, zeros)  # the safe torque (see the module docstring)
    state_next = ca.if_else(ok, state_next, state)
    surface = surface if surface is not None else ca.SX(np.full((n, 1), np.nan))
    diagnostics = ca.vertcat(surface, omega, tau_command, weight_norms)
    step = ca.Function(
        function_name or name.replace("-", "_"),
        [q, v, q_ref, v_ref, a_ref, state, params],
        ca.cse([tau, state_next, diagnostics, status]),  # M0, C0 q̇ + G0 and the placements are built more than once
        list(STEP_INPUTS),
        list(STEP_OUTPUTS),
    )
    v0 = ca.SX.sym("v0", n)
    state0 = observer.initial_state(v0, p) if observer is not None else ca.SX.zeros(0, 1)
    initial = ca.Function(step.name() + "_initial_state", [v0, params], [state0], ["v0", "params"], ["state"])
    return Controller(name, law, observer, n, layout, state_size, step, initial)
