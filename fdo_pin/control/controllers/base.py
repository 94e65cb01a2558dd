"""The controller contract, the law base class, and the one mechanism that turns a law plus an
observer into a step.

A controller is a pure discrete-time step, one CasADi Function::

    step(q, v, q_ref, v_ref, a_ref, state, params) -> (tau, state_next, diagnostics, status)

* ``tau`` (N·m) is the torque to apply, held for one control period, within the effort limits;
* ``state`` is the observer's state (empty without an observer);
* ``params`` packs every gain (:mod:`fdo_pin.control.parameters`), so gains change without new code;
* ``diagnostics`` stacks the controller's :attr:`Controller.diagnostics`, n values each: what the
  law and the observer declare, then the torque command before saturation;
* ``status`` is :data:`STATUS_OK`; or :data:`STATUS_BAD_INPUT` when q, q̇, a reference holds a NaN,
  ±Inf or a magnitude above :data:`INPUT_BOUND`, the state one above :data:`STATE_BOUND`, or a
  parameter lies outside its documented range (``Parameter.bounds``: a NaN, an effort limit ≤ 0, a
  negative gain); or :data:`STATUS_BAD_COMMAND` when the command or the next state came out
  non-finite. On either error ``tau`` is
  the safe torque **zero** and ``state_next = state``: nothing non-finite becomes a torque or
  poisons the observer. Zero, not the last good torque, because the step keeps no memory of it
  and a fault means the caller must stop the arm (brakes or a safe stop); a stale torque held by
  a step that no longer sees the arm is not safe.

The nominal model is ``M0(q) q̈ + C0(q, q̇) q̇ + G0(q) + D̂(q̇_ref) = τ``, with ``D̂`` the friction the
robot declares (URDF ``<dynamics>`` or sidecar: parameters ``friction_viscous``,
``friction_coulomb``) evaluated at the *reference* speed, ``D̂ = η̂_v q̇_ref + μ̂_c tanh(q̇_ref/v_s)``
(D7's v_s = 0.01 rad/s): known friction is fed forward along the planned motion, where the measured
speed would make its sign chatter, and the observer estimates only what the model does not know.
Every law splits its torque into a feedforward part (the model's ``M0 q̈_d + C0 q̇ + G0 + D̂``, or
nothing for PD) and a feedback part; the observer's compensation ``−M0 Ω`` (eq. 22 torque form,
D13, D20, D22) joins the feedback: together they are the *correction*. The torque is then limited
by :func:`priority_saturation` (the model feedforward whole, the correction scaled as one vector
among the joints it drives past their limits, the others given the acceleration they have room
for), and the observer advances with that applied torque:
``f0 + b0 u = M0⁻¹(u − C0 q̇ − G0 − D̂)``, so its estimate stays consistent under saturation.

Where the torque the arm got is not the step's own (a recorded bag replayed open loop,
:mod:`fdo_pin.runlog.openloop`), :attr:`Controller.observe` advances the observer with that torque::

    observe(q, v, q_ref, v_ref, tau, state, params) -> state_next

the same graph as the step's ``state_next``, which is ``observe(…, τ_step, …)`` (on a late drive both
advance the observer with the torque sent d samples ago, kept in the state, and queue ``tau``); inputs the step would
refuse, or a ``tau`` that is not finite or exceeds :data:`INPUT_BOUND`, leave the state as it was.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ...errors import FdoPinError
from ...model.disturbances import SMOOTHING_VELOCITY_RAD_S
from ...model.dynamics import TreeModel, crba, rnea, tree_solve
from ...model.sidecar import JOINT_RANGES
from ...signals import Signal
from ..observers.base import OMEGA, Observer, ObserverInputs
from ..parameters import Parameter, ParameterLayout

STEP_INPUTS = ("q", "v", "q_ref", "v_ref", "a_ref", "state", "params")
STEP_OUTPUTS = ("tau", "state_next", "diagnostics", "status")
# The step's per-joint arguments: (unit on a revolute or continuous joint, unit on a prismatic joint, meaning).
JOINT_ARGUMENTS = {
    "q": ("rad", "m", "measured joint position"),
    "v": ("rad/s", "m/s", "measured joint velocity"),
    "q_ref": ("rad", "m", "reference position"),
    "v_ref": ("rad/s", "m/s", "reference velocity"),
    "a_ref": ("rad/s²", "m/s²", "reference acceleration"),
    "tau": ("N·m", "N", "torque to apply, held until the next step, within effort_limit"),
}
STATUS_OK, STATUS_BAD_INPUT, STATUS_BAD_COMMAND = 0, 1, 2
INPUT_BOUND = 1e8  # rad, rad/s, rad/s²: beyond this an input is a fault; within it no term overflows
# Every entry of a valid state is below this: μ ≈ q̇ (≤ INPUT_BOUND), an FDO weight (‖ŵ_i‖ ≤ m_w ≤
# ACCELERATION_BOUND_RAD_S2 = 1e10 by the projection D10), an NDO z = T̂_d − L q̇ (|L q̇| ≤
# RATE_BOUND_1_S · INPUT_BOUND = 2e14, z(0) included), a sent torque (≤ the largest finite effort
# limit, 1e6); beyond it the state is a fault, and within it M0 Ω and the next state stay finite.
STATE_BOUND = 1e15
STATUS_TEXT = {
    STATUS_OK: "ok",
    STATUS_BAD_INPUT: f"a measured state or reference is not finite or exceeds 1e{math.log10(INPUT_BOUND):.0f} "
                      f"(or the controller state is not finite or exceeds 1e{math.log10(STATE_BOUND):.0f}, "
                      "or a parameter is outside its documented range)",
    STATUS_BAD_COMMAND: "the torque command or the next state is not finite",
}
# Documented ranges of the parameters (Parameter.bounds), in their units. A sampled loop at period
# h is unstable once a rate r has h·r ≥ 2 (forward Euler of ẋ = −r x; the FDO's h·σ, the NDO's h·L,
# the ω h of a linear error loop) or a squared rate h²·r² ≥ 4: a rate above RATE_BOUND_1_S (or a
# squared rate above RATE_SQUARED_BOUND) is unstable at every control period fdo-pin runs.
MIN_CONTROL_PERIOD_S = 1e-6  # log stamps are integer ns, and no arm's control loop runs faster than 1 MHz
MAX_CONTROL_PERIOD_S = 1.0  # ... nor slower than 1 Hz
RATE_BOUND_1_S = 2 / MIN_CONTROL_PERIOD_S  # 2e6 s⁻¹
RATE_SQUARED_BOUND = RATE_BOUND_1_S**2  # 4e12 s⁻²
ACCELERATION_BOUND_RAD_S2 = 1e10  # a joint acceleration no actuator gives (100 × INPUT_BOUND's rad/s²)
SHAPE_BOUND = 1e6  # a shape gain of a surface (α, β, C1, ...): 1e-6 to 1e6 × its unit

TAU_COMMAND = Signal("tau_command", "N·m", "torque command before saturation", "τ_cmd", "torque_command")

COMMON_PARAMETERS = (
    Parameter("control_period", "s", "sample time h of the discrete step (observers integrate over it)",
              bounds=(MIN_CONTROL_PERIOD_S, MAX_CONTROL_PERIOD_S)),
    Parameter("effort_limit", "N·m", "actuator limit |τ_i| ≤ τ_max,i (D19), at most the robot's; inf for none",
              per_joint=True, constraint="limit", bounds=JOINT_RANGES["effort_limit"]),
    Parameter("friction_viscous", "N·m·s/rad", "nominal viscous friction η̂_v, fed forward at q̇_ref",
              per_joint=True, constraint="nonnegative", bounds=JOINT_RANGES["viscous_friction"]),
    Parameter("friction_coulomb", "N·m", "nominal Coulomb friction μ̂_c, fed forward at q̇_ref", per_joint=True,
              constraint="nonnegative", bounds=JOINT_RANGES["coulomb_friction"]),
)


@dataclass(frozen=True)
class DesignPoint:
    """What default gains are derived from: the robot over its operating range (:mod:`fdo_pin.control.design`)."""

    dof: int
    inertia_scale: np.ndarray  # median M0_ii over the operating range, kg·m² (kg)
    acceleration_authority: np.ndarray  # largest Σ_j |M0⁻¹_ij| τ_max,j over the range, rad/s²
    effort_limit: np.ndarray  # N·m, inf where the URDF gives none
    viscous_friction: np.ndarray  # the robot's declared friction, N·m·s/rad
    coulomb_friction: np.ndarray  # N·m
    control_period: float  # s
    position_low: np.ndarray  # operating range, rad
    position_high: np.ndarray
    speed_max: np.ndarray  # largest speed in the operating range, rad/s
    bandwidth: np.ndarray  # ω_c, rad/s per joint: the linear closed-loop bandwidth every law is given
    observer_period: float  # s: the period the observer is sized to (h on the ideal drive, longer on a late one)
    drive: dict = field(default_factory=dict)  # the [hardware] keys it was designed for (empty: ideal drive)
    command_delay: int = 0  # samples d from a command to its effect in the measurement (0: the sample's own)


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
    nonlinear_effects: ca.SX  # C0(q, q̇) q̇ + G0(q) + D̂(q̇_ref), N·m
    gravity: ca.SX  # G0(q), N·m
    tree: TreeModel
    p: dict[str, ca.SX]


@dataclass(frozen=True)
class LawTorque:
    """A law's torque, ``feedforward + feedback`` (N·m, n each), and its declared diagnostics.

    A law whose feedback is ``M0 a_fb`` gives the acceleration ``a_fb`` (rad/s²) as
    ``feedback_acceleration`` and ``feedback = None``: the step then forms its correction as the one
    product ``M0 (a_fb − Ω)`` and knows the acceleration it asks, ``a* = a_fb − Ω``, without a solve.
    """

    feedforward: ca.SX
    feedback: ca.SX | None  # N·m; None when feedback_acceleration is given
    signals: dict[str, ca.SX]  # one n-vector per name of Law.diagnostics
    feedback_acceleration: ca.SX | None = None  # rad/s²: feedback = M0 · feedback_acceleration

    def __post_init__(self) -> None:
        if (self.feedback is None) == (self.feedback_acceleration is None):
            raise FdoPinError("LawTorque", "needs exactly one of feedback (N·m) and feedback_acceleration (rad/s²)")


class Law(abc.ABC):
    """A control law: its parameters and their defaults, its diagnostics, its torque.

    A subclass sets ``diagnostics`` if it publishes signals, lists its parameters, derives defaults
    from a :class:`DesignPoint`, and writes its equations in :meth:`torque`; its name is its
    registry key (:data:`fdo_pin.control.controllers.REGISTRY`).
    """

    diagnostics: tuple[Signal, ...] = ()

    @abc.abstractmethod
    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        """The law's parameters (names, units, constraints)."""

    @abc.abstractmethod
    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        """A value for every parameter, sized for the robot at ``design``."""

    def validate(self, values: Mapping[str, np.ndarray], source: object) -> None:
        """Cross-parameter checks beyond each parameter's own constraint (none by default)."""

    @abc.abstractmethod
    def torque(self, inputs: LawInputs) -> LawTorque:
        """The torque without observer compensation."""


def saturate(x: ca.SX, limit: ca.SX) -> ca.SX:
    """Element-wise clip of ``x`` to ``[−limit, limit]``; a NaN stays NaN, so that the step's status
    sees it (``fmin``/``fmax`` would return a limit for it, a finite torque nobody asked for)."""
    return ca.if_else(x > limit, limit, ca.if_else(x < -limit, -limit, x))


def largest_scale(start: ca.SX, rate: ca.SX, bound: ca.SX) -> ca.SX:
    """The largest ``λ ≥ 0`` with ``|start_i + λ rate_i| ≤ bound_i`` for every i (``inf`` if none
    binds): entry i allows ``λ ≤ (bound_i − sgn(rate_i) start_i)/|rate_i|``; an entry already
    outside its bound at λ = 0 constrains nothing (it is clipped)."""
    allowed = ca.if_else(
        ca.logic_and(ca.fabs(start) <= bound, rate != 0),
        (bound - ca.sign(rate) * start) / ca.fmax(ca.fabs(rate), 1e-300),
        np.inf,
    )
    return ca.mmin(allowed)


def priority_saturation(feedforward: ca.SX, feedback: ca.SX, limit: ca.SX, mass_matrix: ca.SX,
                        spd_solve: Callable[[ca.SX, ca.SX], ca.SX] = ca.solve, asked: ca.SX | None = None) -> ca.SX:
    """The torque within the limits: the model feedforward whole, the correction scaled as one
    vector among the joints it drives past their limits, and as much of the acceleration it asks
    as the others have room for.

    The correction ``τ_fb`` (the law's feedback and the observer's compensation, see
    :func:`build_step`; kept whole, an estimate swinging with Coulomb friction held Talos's 3 N·m
    joint in saturation and left the feedback no authority) asks the acceleration
    ``a* = M0⁻¹ τ_fb`` (``asked`` where the caller has it, else solved). Scaling it as one vector by
    the largest ``λ* ∈ [0, 1]`` within the limits
    keeps that direction (``a = λ* a*``; clipping each joint instead bends it through M0: Panda,
    whose 0.1 rad start asks every joint for more than its limit, joints 1 and 3 for 23 and 21 ×,
    diverges that way), but one weak joint then throttles all the others (TIAGo's 3 N·m wrist,
    asked 20 × its limit, scales every correction to 5 %, and the arm diverges). So:

    * the joints S with ``|τ_ff,i + τ_fb,i| > L_i`` get the directional command ``τ_ff + λ* τ_fb``;
    * the others, U, get the correction ``c_U`` under which their acceleration is ``λ a*_U`` with S's
      torques fixed, i.e. with ``z = (c_U, a_S)``, ``(M0 P_S − P_U) z = λ* P_S τ_fb − λ M0 P_U a*``
      (P the joint masks; the determinant is ``± det M0_SS ≠ 0``), affine in λ; λ is the largest in
      ``[λ*, 1]`` keeping U within its limits.

    At ``λ = λ*`` the solution is ``λ* τ_fb`` itself (``M0 a* = τ_fb``), so
    ``z(λ) = λ* τ_fb + (λ − λ*) dz/dλ`` and only ``dz/dλ`` is solved: its S rows from
    ``M0_SS a_S = (−M0 P_U a*)_S``, as ``(P_S M0 P_S + P_U) a = P_S rhs`` (SPD, M0's sparsity:
    ``spd_solve``, the tree's LᵀDL in the step), its U rows ``c_U = (M0 a_S − rhs)_U``. The command
    is the directional one or one that gives the joints with room more of the acceleration asked,
    without bending it among them; it equals ``τ_ff + τ_fb`` when no joint would exceed its limit
    and the directional command when every joint would; it never exceeds a limit (a joint whose
    feedforward alone does is clipped).
    """
    directional = ca.fmax(0, ca.fmin(1, largest_scale(feedforward, feedback, limit)))  # λ*
    clipped = ca.fabs(feedforward + feedback) > limit  # S
    free = 1 - clipped  # U
    if asked is None:
        asked = spd_solve(mass_matrix, feedback)  # a*
    masked = ca.mtimes(ca.diag(clipped), ca.mtimes(mass_matrix, ca.diag(clipped))) + ca.diag(free)  # SPD, M0's pattern
    held = -ca.mtimes(mass_matrix, free * asked)  # the right-hand side of dz/dλ
    a_s = spd_solve(masked, clipped * held)
    rate = free * (ca.mtimes(mass_matrix, a_s) - held)  # dz/dλ on U: c_U per unit λ
    command = feedforward + directional * feedback  # the directional command, U's at λ = λ*
    extra = ca.fmin(1 - directional, largest_scale(free * command, rate, limit))  # λ − λ*
    return saturate(ca.if_else(clipped, command, command + extra * rate), limit)


def all_finite(x: ca.SX) -> ca.SX:
    """1 if every entry of ``x`` is finite, else 0 (a NaN or ±Inf anywhere).

    ``Σ 2⁻¹⁰⁰⁰ x_i`` is NaN or ±Inf exactly when some entry is (the scale keeps finite sums from
    overflowing: each term is below 2²⁴ in magnitude; +Inf and −Inf together give NaN), and
    ``|·| < inf`` is false for all three. CasADi folds ``x == x`` to 1, so a direct NaN test would
    vanish from the graph; this one survives into the generated C (tested there).
    """
    if x.numel() == 0:
        return ca.SX(1)
    return ca.fabs(ca.sum1(ca.vec(x) * 2.0**-1000)) < np.inf


def all_within(x: ca.SX, bound: float) -> ca.SX:
    """1 if every ``|x_i| ≤ bound`` (a NaN fails: every comparison with NaN is false)."""
    return ca.sum1(ca.fabs(ca.vec(x)) <= bound) == x.numel()


def signed_power(x: ca.SX, exponent: ca.SX) -> ca.SX:
    """``x^[a] = sgn(x) |x|^a`` (docs/method.md §1); finite for every finite x when a ≥ 0."""
    return ca.sign(x) * ca.fabs(x) ** exponent


@dataclass(frozen=True)
class Controller:
    """A built controller for one robot: its step Function, parameter layout and signals."""

    name: str
    law: Law
    observer: Observer | None
    dof: int
    layout: ParameterLayout
    state_size: int
    step: ca.Function
    initial: ca.Function  # (v0, params) -> (state at t = 0, status): BAD_INPUT and state 0 on a bad v0 or params
    observe: ca.Function  # (q, v, q_ref, v_ref, tau, state, params) -> state advanced with an applied tau
    diagnostics: tuple[Signal, ...]  # the blocks of the step's diagnostics output, in order

    def check(self, values: Mapping[str, object], source: object = "values") -> dict[str, np.ndarray]:
        """Validate a full set of parameter values (CLI/TOML edge); ``source`` names them in a refusal."""
        checked = self.layout.check(values, source)
        self.law.validate(checked, source)
        if self.observer is not None:
            self.observer.validate(checked, source)
        return checked

    def initial_state(self, v0: np.ndarray, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """Observer state at t = 0 for measured velocity ``v0`` (rad/s, finite, at most
        :data:`INPUT_BOUND`, one per joint; empty without an observer); ``values`` as :meth:`check`
        returns them (a value outside its documented range is refused here as the C API refuses it)."""
        try:
            velocity = np.asarray(v0, dtype=float)
        except (TypeError, ValueError):
            velocity = None
        if velocity is None or velocity.size != self.dof or velocity.ndim != 1:
            raise FdoPinError("v0", f"must be {self.dof} velocities (rad/s), got {v0!r:.80}")
        if not np.all(np.isfinite(velocity)):
            raise FdoPinError("v0", f"is not finite: {velocity.tolist()}")
        if np.any(np.abs(velocity) > INPUT_BOUND):
            raise FdoPinError("v0", f"exceeds {INPUT_BOUND:g} rad/s: {velocity.tolist()}")
        state, status = self.initial(velocity, self.layout.pack(values))
        if int(status) != STATUS_OK:
            self.layout.check(values, "values")  # names the parameter outside its range
        return np.asarray(state).reshape(-1)

    def default_values(self, design: DesignPoint) -> dict[str, np.ndarray]:
        """Every parameter's default at ``design``: the shared ones (control period h in s, effort
        limits in N·m, the declared friction fed forward), then the law's and the observer's."""
        require_design(design)
        values = {"control_period": np.array([design.control_period]), "effort_limit": design.effort_limit.copy(),
                  "friction_viscous": design.viscous_friction.copy(), "friction_coulomb": design.coulomb_friction.copy()}
        values.update(self.law.default_values(design))
        if self.observer is not None:
            values.update(self.observer.default_values(design))
        return values


def require_design(design: object) -> DesignPoint:
    """``design`` if it is a :class:`DesignPoint`, else refused naming it."""
    if not isinstance(design, DesignPoint):
        raise FdoPinError("design", f"must be a DesignPoint (see fdo_pin.control.design.design_point), got "
                                    f"{type(design).__name__}")
    return design


def build_step(
    name: str, tree: TreeModel, law: Law, observer: Observer | None, function_name: str | None = None,
    command_delay: int = 0,
) -> Controller:
    """Compose ``law`` and ``observer`` into the step Function for ``tree``'s nominal model.

    ``function_name`` names the CasADi Function (and so the generated C symbol); default: ``name``
    with ``-`` replaced by ``_``. ``command_delay`` d > 0 (samples; with an observer) makes the
    observer advance with the torque sent d samples ago, the one whose effect the measurement shows
    on a late drive (:func:`fdo_pin.control.design.command_delay`): the state then ends with the
    last d applied torques, newest first, zero at the start (nothing has been sent).
    """
    n = tree.dof
    observer_parameters = observer.parameters(n) if observer is not None else ()
    layout = ParameterLayout(COMMON_PARAMETERS + law.parameters(n) + observer_parameters, n)
    command_delay = command_delay if observer is not None else 0
    observer_size = observer.state_size(n) if observer is not None else 0
    state_size = observer_size + command_delay * n
    q, v, q_ref, v_ref, a_ref = (ca.SX.sym(label, n) for label in STEP_INPUTS[:5])
    full_state, params = ca.SX.sym("state", state_size), ca.SX.sym("params", layout.size)
    state, sent = full_state[:observer_size], full_state[observer_size:]  # sent: τ_{k−1} … τ_{k−d}
    p = layout.symbols(params)

    mass_matrix = crba(tree, q)
    zeros = ca.SX.zeros(n, 1)
    gravity = rnea(tree, q, zeros, zeros)
    friction = p["friction_viscous"] * v_ref + p["friction_coulomb"] * ca.tanh(v_ref / SMOOTHING_VELOCITY_RAD_S)
    nonlinear_effects = rnea(tree, q, v, zeros) + friction  # C0 q̇ + G0 + D̂(q̇_ref)
    law_torque = law.torque(LawInputs(q, v, q_ref, v_ref, a_ref, q - q_ref, v - v_ref, mass_matrix,
                                      nonlinear_effects, gravity, tree, p))
    feedforward, signals = law_torque.feedforward, dict(law_torque.signals)
    asked = law_torque.feedback_acceleration  # M0⁻¹ × the correction, where the law gives it
    dt = p["control_period"]

    def advanced(applied: ca.SX) -> tuple[ca.SX, dict[str, ca.SX]]:
        """The observer's next state and signals under the applied torque (the state itself without one)."""
        if observer is None:
            return state, {}
        nominal_acceleration = tree_solve(tree, mass_matrix, applied - nonlinear_effects)  # f0 + b0 u (eq. 4)
        return observer.step(state, ObserverInputs(q, v, q_ref, v_ref, nominal_acceleration, dt, p))

    if observer is not None:
        omega = observer.estimate(state, ObserverInputs(q, v, q_ref, v_ref, zeros, dt, p))
        signals[OMEGA.name] = omega  # −M0 Ω (D13) joins the correction, scaled with the feedback
        if asked is not None:
            asked = asked - omega
    if asked is not None:
        correction = ca.mtimes(mass_matrix, asked)
    else:
        correction = law_torque.feedback - (ca.mtimes(mass_matrix, omega) if observer is not None else 0)
    tau_command = feedforward + correction
    tau = priority_saturation(feedforward, correction, p["effort_limit"], mass_matrix,
                              lambda matrix, rhs: tree_solve(tree, matrix, rhs), asked)
    acting = sent[-n:] if command_delay else tau  # the torque whose effect the measurement shows
    state_next, observer_signals = advanced(acting)
    # finite exactly when state_next is (the sent torques are the accepted state's, or tau, tested beside it)
    witness = observer.finiteness_witness(state_next, observer_signals) if observer is not None else state_next
    signals.update(observer_signals)
    signals[TAU_COMMAND.name] = tau_command
    if command_delay:
        state_next = ca.vertcat(state_next, tau, sent[:-n])
    params_ok = layout.within_ranges(params)

    def valid_inputs(*vectors: ca.SX) -> ca.SX:
        """1 if ``vectors`` are within :data:`INPUT_BOUND`, the state within :data:`STATE_BOUND` and
        every parameter in its documented range."""
        return ca.logic_and(ca.logic_and(all_within(ca.vertcat(*vectors), INPUT_BOUND),
                                         all_within(full_state, STATE_BOUND)), params_ok)

    inputs_ok = valid_inputs(q, v, q_ref, v_ref, a_ref)
    status = ca.if_else(inputs_ok, ca.if_else(all_finite(ca.vertcat(tau_command, tau, witness)), STATUS_OK,
                                              STATUS_BAD_COMMAND), STATUS_BAD_INPUT)
    ok = status == STATUS_OK
    tau = ca.if_else(ok, tau, zeros)  # the safe torque (see the module docstring)
    state_next = ca.if_else(ok, state_next, full_state)

    declared = law.diagnostics + (observer.diagnostics if observer is not None else ()) + (TAU_COMMAND,)
    diagnostics = ca.vertcat(*[signals[signal.name] for signal in declared])
    step = ca.Function(
        function_name or name.replace("-", "_"),
        [q, v, q_ref, v_ref, a_ref, full_state, params],
        ca.cse([tau, state_next, diagnostics, status]),  # M0, C0 q̇ + G0 and the placements are built more than once
        list(STEP_INPUTS),
        list(STEP_OUTPUTS),
    )
    v0 = ca.SX.sym("v0", n)
    state0 = observer.initial_state(v0, p) if observer is not None else ca.SX.zeros(0, 1)
    state0 = ca.vertcat(state0, ca.SX.zeros(command_delay * n, 1))
    start_ok = ca.logic_and(all_within(v0, INPUT_BOUND), params_ok)
    initial = ca.Function(step.name() + "_initial_state", [v0, params],
                          [ca.if_else(start_ok, state0, ca.SX.zeros(state_size, 1)),
                           ca.if_else(start_ok, STATUS_OK, STATUS_BAD_INPUT)],
                          ["v0", "params"], ["state", "status"])
    applied = ca.SX.sym("tau", n)
    observed = advanced(sent[-n:] if command_delay else applied)[0]  # as the step: the torque whose effect shows
    if command_delay:
        observed = ca.vertcat(observed, applied, sent[:-n])
    observe = ca.Function(step.name() + "_observe", [q, v, q_ref, v_ref, applied, full_state, params],
                          [ca.if_else(valid_inputs(q, v, q_ref, v_ref, applied), observed, full_state)],
                          ["q", "v", "q_ref", "v_ref", "tau", "state", "params"], ["state_next"])
    return Controller(name, law, observer, n, layout, state_size, step, initial, observe, declared)
