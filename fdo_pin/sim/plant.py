"""The simulated robot: the *true* model, its friction and external torques, and how it is integrated.

The plant is not the controller's model: the true model may carry a payload, scaled inertias or
armature, friction and external torques the controller never sees. The control torque is held for
the control period (zero-order hold); the plant takes ``substeps`` steps of size ``h`` inside it.
External torques are a piecewise-constant table (:class:`ExternalTable`), sampled at the start of
each substep and held over it, so an edge on a substep boundary is exact.

Two Python plants sit behind one contract (:class:`Plant`: advance the true robot one control
period under a held torque, or one torque per substep from a drive): :class:`PinocchioPlant` here
(the reference) and MuJoCo (:mod:`fdo_pin.sim.mujoco_plant`); the native plant (:mod:`fdo_pin.sim.native`) replaces the whole loop
with one compiled call and runs the same schemes in C, with the solver constants below written into
its glue header. All of them take their inputs from one preparation, :func:`prepare_run` (reference,
sensor noise, external table, friction, true-model parameters), so they see bit-identical inputs.

Integration schemes (``FRICTION_SCHEMES``), for ``M(q) q̈ = τ − d(t) − D(q̇) − C q̇ − G`` with
``D(q̇) = η_v q̇ + μ_c tanh(q̇/v_s)``:

* ``explicit``: classical RK4 on the whole right-hand side. Smoothed Coulomb friction is stiff on
  light links (``λ ≈ (η_v + μ_c/v_s)/M_ii``), so RK4 needs ``|λ| h ≤ 0.25``: 10³–10⁶ substeps per
  period on z1, xarm7 or the Allegro hand (:func:`explicit_substeps`). This is the fine-step reference.
* ``imex``: the IMEX Runge–Kutta scheme ARS(2,2,2) (Ascher, Ruuth & Spiteri 1997): the rigid body
  (``q̇ = v``, ``v̇ = M⁻¹(τ − d − C v − G)``) explicit, friction ``v̇ = −M⁻¹ D(v)`` implicit, with
  ``γ = 1 − 1/√2``, ``δ = 1 − 1/(2γ)``::

      A₁ = a(q, v)
      Q₂ = q + γh v,               V₂: M(Q₂)(V₂ − v − γh A₁) + γh D(V₂) = 0
      A₂ = a(Q₂, V₂),              G₂ = (V₂ − v − γh A₁)/(γh)
      Q₃ = q + h(δ v + (1−δ) V₂),  V₃: M(Q₃)(V₃ − v − h(δA₁ + (1−δ)A₂) − h(1−γ)G₂) + γh D(V₃) = 0
      q ← Q₃, v ← V₃

  Each implicit stage is a backward-Euler friction solve (:func:`implicit_friction`): D is diagonal
  and monotone, so the stage velocity is the unique minimiser of a strictly convex function, found
  by a damped Newton iteration that gives way to a majorize–minimize step where the stick–slip
  kink defeats the linearization, and so converges from any start. The positions use the
  post-friction stage velocities, so a stuck joint does not fly between stages (operator
  splitting, tried first, moved q by ``½h²a`` per step and was first order). Error bound: second order in h (local error ``O(h³)``) on the
  resolved modes; the implicit part is L-stable, so a mode with ``λh ≫ 1`` is damped onto its
  slow manifold, never amplified. Substeps: :func:`imex_substeps` per period, more in the periods
  where a joint reverses (:class:`ReversalSubsteps`): at the fixed count the observer's residual
  (on UR5's elbow 0.0115 rad/s² against T_d's 10.9) changes almost only there (99.99 % of the
  change at |q̇| < 0.05 rad/s), where the friction's slope μ_c/v_s turns the scheme's second-order
  velocity error into a spike of the true q̈, and its RMS moves by 1.8 % on UR5 and 2.6 % on the
  Section 7 arm. The largest change of a reported figure against the fine-step explicit reference
  is listed in docs/benchmarks.md (``python benchmarks/friction_accuracy.py``).
* ``auto`` (default): ``explicit`` where friction is not stiff (it needs no more substeps than
  ``imex``: the paper arm), else ``imex`` (:func:`integration`).

Flexible joints (the drive's ``joint_stiffness``, :mod:`fdo_pin.model.hardware`): the state gains
the rotors ``(θ, θ̇)`` (rows ``P = (q, θ)``, ``V = (q̇, θ̇)``), integrated with the links by the same
scheme: the spring ``s = K (θ − q) + D (θ̇ − q̇)`` replaces the torque on the flexible links and
``θ̈ = (τ − s − F(θ̇)) / B`` is the rotors'. The spring is explicit, friction (on the rigid joints'
links and on the flexible joints' rotors, ``M`` replaced by ``diag(B)``) stays implicit under
``imex``, so a light rotor's stiff friction needs no more substeps than a light link's. The spring
mode is resolved: ``h max(ω, λ_D) ≤ 0.25`` under RK4, ``≤ 0.1`` under IMEX (:func:`_modes`,
:func:`explicit_substeps`, :func:`imex_substeps`). The links' true model has no armature on the
flexible joints (:func:`link_side`): their rotor inertia is B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import pinocchio as pin

from ..errors import FdoPinError
from ..model.disturbances import Friction
from ..model.robot import Robot
from .drive import DriveInputs, resolve
from .trajectories import soft_start

FRICTION_SCHEMES = ("imex", "explicit", "auto")  # index = the native loop's scheme code (auto is resolved first)
EXPLICIT_STIFFNESS_TARGET = 0.25  # largest |λ h| accepted for explicit RK4 (stability limit ≈ 2.8)
IMEX_RATE_TARGET = 1.0  # largest λ h of a resolved friction mode with implicit friction
IMEX_SLAVED_RATE = 30.0  # λ dt above which a friction mode is slaved at the control period
REVERSAL_RATE_TARGET = 0.25  # largest λ(q̇) h of a resolved friction mode in a period where its joint reverses
SPRING_IMEX_TARGET = 0.1  # largest ω h of a flexible joint's spring mode under the imex scheme
NEWTON_TOLERANCE = 1e-8  # a full Newton step below this × max(1, ‖v‖∞ in rad/s) is the last
NEWTON_MAX_ITERATIONS = 60
LINE_SEARCH_HALVINGS = 40
MIN_NEWTON_FRACTION = 0.125  # a Newton step cut below this fraction gives way to a majorize–minimize step
MAJORIZED_EXTRAPOLATIONS = 6  # the majorized step is stretched by up to 2⁶ while Φ falls
IMEX_GAMMA = 1.0 - 1.0 / math.sqrt(2.0)
SOLVER_CONSTANTS = {name: globals()[name] for name in (  # what the native loop is compiled with (native_glue.h)
    "NEWTON_TOLERANCE", "NEWTON_MAX_ITERATIONS", "LINE_SEARCH_HALVINGS", "MIN_NEWTON_FRACTION",
    "MAJORIZED_EXTRAPOLATIONS", "IMEX_GAMMA")}
CONFIGURATION_SAMPLES = 20  # points of the reference at which the substeps are sized


@dataclass(frozen=True)
class Mismatch:
    """How the true robot differs from the nominal one the controller knows."""

    payload_kg: float = 0.0  # point mass added at the last link's centre of mass
    last_link_mass_scale: float = 1.0  # the paper's config B: true m2 = 1.2 × nominal
    mass_scale: float = 1.0  # every link's mass and inertia
    armature_scale: float = 1.0

    def apply(self, robot: Robot) -> Robot:
        """A copy of ``robot`` whose model is the true one."""
        model = pin.Model(robot.model)
        for i, scale in enumerate(self.body_scales(robot.dof)):
            model.inertias[i + 1] = _scaled_inertia(model.inertias[i + 1], scale)
        last = model.njoints - 1
        if self.payload_kg > 0:
            lever = model.inertias[last].lever
            model.inertias[last] = model.inertias[last] + pin.Inertia(self.payload_kg, lever, np.zeros((3, 3)))
        model.armature = robot.armature * self.armature_scale
        return replace(robot, model=model, armature=np.array(model.armature))

    def body_scales(self, dof: int) -> np.ndarray:
        """Scale of each body's whole spatial inertia (mass, first moment, rotational inertia)."""
        scales = np.full(dof, self.mass_scale)
        scales[-1] *= self.last_link_mass_scale
        return scales

    def parameters(self, dof: int) -> np.ndarray:
        """The true-model parameter vector of the native plant (:func:`fdo_pin.sim.native.plant_functions`):
        ``[body scale (n), payload kg (1), armature scale (n)]``."""
        return np.concatenate([self.body_scales(dof), [self.payload_kg], np.full(dof, self.armature_scale)])


def _scaled_inertia(inertia: pin.Inertia, scale: float) -> pin.Inertia:
    return pin.Inertia(inertia.mass * scale, inertia.lever, inertia.inertia * scale)


@dataclass(frozen=True)
class ExternalTable:
    """Piecewise-constant external torques: ``values[j]`` (N·m per joint) on ``[edges[j], edges[j+1])``.

    ``edges[0] = −inf`` with zero torque, so every sum of steps and square waves is exact; each
    interval's value is the disturbances' sum at its midpoint (robust to rounding at an edge).
    """

    edges: np.ndarray  # (m,) s, increasing, edges[0] = -inf
    values: np.ndarray  # (m, n) N·m

    @staticmethod
    def from_scenario(disturbances, dof: int, edges: list[float], end: float) -> "ExternalTable":
        """Tabulate ``disturbances`` (objects with ``torque(t)``) switching at ``edges`` up to ``end`` s."""
        times = sorted({e for e in edges if e < end})
        bounds = [*times, end]
        values = [np.zeros(dof)]
        for start, stop in zip(bounds[:-1], bounds[1:]):
            middle = 0.5 * (start + stop)
            values.append(sum((d.torque(middle) for d in disturbances), np.zeros(dof)))
        return ExternalTable(np.array([-np.inf, *times]), np.array(values))

    def at(self, t: float) -> np.ndarray:
        """Torque at time ``t`` (s)."""
        return self.values[int(np.searchsorted(self.edges, t, side="right")) - 1]


@dataclass(frozen=True)
class RunInputs:
    """Everything a plant needs for one run, as arrays (shared by every plant so they agree exactly)."""

    times: np.ndarray  # (N+1,) s, t_k = k·dt
    q_ref: np.ndarray  # (N+1, n) rad
    v_ref: np.ndarray
    a_ref: np.ndarray
    noise: np.ndarray | None  # (N+1, 2, n): additive noise on q and q̇ at each sample
    quantum: float  # encoder resolution (rad), 0 for none
    external: ExternalTable
    friction: Friction | None
    plant_parameters: np.ndarray  # Mismatch.parameters
    substeps: int
    scheme: str
    dt: float
    drive: DriveInputs | None = None  # the hardware between controller and joints; None: ideal
    reversal: "ReversalSubsteps | None" = None  # more substeps where a joint reverses (imex); None: substeps always


class Trace:
    """What a run records, row k for sample k (units of fdo_pin.sim.simulate.RunInfo.signals), filled in place by
    the loop (Python or C): q, q̇, τ, T_d (N+1, n) and the controller's diagnostics block."""

    def __init__(self, steps: int, dof: int, diagnostics_size: int) -> None:
        self.q, self.v, self.tau, self.td = (np.full((steps, dof), np.nan) for _ in range(4))
        self.diagnostics = np.full((steps, diagnostics_size), np.nan)


def prepare_run(true_robot: Robot, scenario, scheme: str = "auto") -> RunInputs:
    """Scenario -> arrays: the reference at every sample, the seeded sensor noise (drawn in the
    simulator's order: n values for q, then n for q̇, per sample), the external table, and the
    integration scheme and substeps (:func:`integration`; under ``imex`` at its automatic count, more
    where a joint reverses: :func:`reversal_substeps`), the drive (:func:`fdo_pin.sim.drive.resolve`),
    and the native plant's true-model parameters (armature 0 on flexible joints, :func:`link_side`)."""
    n = true_robot.dof
    steps = scenario.steps + 1  # samples 0..N: t = duration is recorded, and then held one more period
    times = np.arange(steps) * scenario.dt
    q_ref, v_ref, a_ref = scenario.trajectory.evaluate(times)
    if scenario.soft_start_s > 0:
        offsets = soft_start(times, scenario.q0 - q_ref[0], scenario.v0 - v_ref[0], scenario.soft_start_s)
        q_ref, v_ref, a_ref = q_ref + offsets[0], v_ref + offsets[1], a_ref + offsets[2]
    noise = None
    if scenario.noise is not None:
        rng = np.random.default_rng(scenario.noise.seed)  # standard normals in that order, then scaled:
        scales = np.array([scenario.noise.position_std, scenario.noise.velocity_std])[None, :, None]
        noise = rng.standard_normal((steps, 2, n)) * scales  # the same numbers as normal(0, std, n) per row
    quantum = scenario.quantization.position_resolution if scenario.quantization is not None else 0.0
    external = ExternalTable.from_scenario(scenario.external, n, scenario.edges(), steps * scenario.dt)
    configurations = np.vstack([scenario.q0, q_ref[:: max(1, steps // CONFIGURATION_SAMPLES)]])
    configurations = configurations[np.all(np.isfinite(configurations), axis=1)]  # a NaN q0 stops the run later
    drive = resolve(scenario.hardware, true_robot, scenario.dt, steps, scenario.seed, quantum)
    automatic = scenario.substeps is None  # the rules need M⁻¹ at the configurations: computed once for both
    modes = _modes(true_robot, configurations, drive) if automatic or scheme == "auto" else None
    scheme, substeps = integration(true_robot, scenario.friction, configurations, scenario.dt, scheme, scenario.substeps,
                                   drive, modes)
    reversal = reversal_substeps(true_robot, scenario.friction, configurations, scenario.dt, substeps, drive, modes) \
        if scheme == "imex" and automatic else None
    parameters = scenario.mismatch.parameters(n)
    if drive is not None:  # the native plant's link side: no armature on the flexible joints (link_side)
        parameters[n + 1 :] = np.where(drive.flexible, 0.0, parameters[n + 1 :])
    return RunInputs(times, q_ref, v_ref, a_ref, noise, quantum, external, scenario.friction,
                     parameters, substeps, scheme, scenario.dt, drive, reversal)


class Plant(Protocol):
    """Advance the true robot one control period ``[t, t + dt]`` under the torque τ (N·m): held
    over the period (shape (n,)), or one value per substep (shape (substeps, n), from a drive).

    Returns ``(q, q̇ at t + dt, true q̈ at t)``; the acceleration (rad/s², friction and external
    torques included) gives the recorded lumped disturbance T_d.
    """

    def advance(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class FrictionSolveFailed(RuntimeError):
    """The implicit friction solve met a non-finite velocity or mass matrix (the run stops there)."""


def implicit_friction(mass_matrix: np.ndarray, v: np.ndarray, h: float, friction: Friction) -> np.ndarray:
    """Backward-Euler friction step: the ``x`` (rad/s) with ``M (x − v) + h D(x) = 0``.

    ``F(x) = M(x − v) + h D(x)`` is the gradient of the strictly convex
    ``Φ(x) = ½(x − v)ᵀM(x − v) + h Σ_i (½η_i x_i² + μ_i v_s log cosh(x_i/v_s))``, so the root is
    unique. Newton (Jacobian ``M + h diag(D'(x))``, SPD) starts from the decoupled stick–slip
    solution ``x_i = sgn(v_i) max(0, |v_i| − h μ_i/M_ii) / (1 + h η_i/M_ii)`` (exact for diagonal
    M as v_s → 0). Each step is halved until it decreases Φ by the Armijo amount (steps larger
    than v_s, where tanh saturates and the linearization overshoots) or ``‖F‖`` by the factor
    ``1 − 10⁻⁴ α`` (smaller steps, where Φ's decrease drowns in rounding). A full step below
    ``NEWTON_TOLERANCE · max(1, ‖v‖∞)`` (relative for fast joints, whose rounding exceeds any
    absolute bound) is taken without a line search and ends it: quadratic at the end. After a full
    Newton step smaller than v_s (where the linearization holds), that test first takes the chord
    step ``−J⁻¹F`` with the step's own Jacobian J (in C, its factorization: no new one). Below the
    tolerance it is taken and ends the solve: Newton then chord is Shamanskii's method, of order
    three (the Newton step's error is squared, the chord step's multiplied by the Jacobian's change
    over the full step, which the bound on that step keeps moderate). Measured on 4000 random
    problems (n ≤ 7, cond M ≤ 10⁴, v_s ≥ 10⁻⁴ rad/s, h ≤ 3 ms): the end is within 0.04 tolerances of
    the root (4·10⁻⁴ ending on a Newton step). Above the tolerance, Newton goes on from the new point:
    the chord changes no step of the iteration, only the test that ends it.

    At the edge: where the line search cuts a step below :data:`MIN_NEWTON_FRACTION` (the tangent
    of a saturated tanh says nothing of the stiction a joint crosses into on its way through zero;
    on an ill-conditioned M, a heavy mode coupled to a light one, it cuts every step), the iterate
    takes a majorize–minimize step instead (:func:`_majorized_step`), which decreases Φ by
    construction, so the solve converges from any start on any SPD M. Measured on 4·10⁴ random
    problems (n ≤ 7, cond M ≤ 10⁷, v_s ≥ 10⁻⁴ rad/s, h ≤ 3 ms): at most 27 iterations, none
    failed. A majorized step that no
    longer lowers Φ in floating point ends the solve at x (the minimiser to Φ's rounding: velocities
    of 10⁷ rad/s on an ill-conditioned M). The only failure left is a non-finite velocity or mass
    matrix (:class:`FrictionSolveFailed`). The native loop runs the
    same iteration in C.
    """
    viscous, coulomb, smoothing = friction.viscous, friction.coulomb, friction.smoothing_velocity

    def residual_at(x):
        slope = np.tanh(x / smoothing)
        residual = mass_matrix @ (x - v) + h * (viscous * x + coulomb * slope)
        return residual, float(np.sqrt(residual @ residual)), slope

    diagonal = np.diag(mass_matrix)
    tolerance = NEWTON_TOLERANCE * max(1.0, float(np.max(np.abs(v))))
    x = np.sign(v) * np.maximum(0.0, np.abs(v) - h * coulomb / diagonal) / (1.0 + h * viscous / diagonal)
    residual, norm, slope = residual_at(x)
    chord = None  # the Jacobian of a full Newton step near the root, just taken
    for _ in range(NEWTON_MAX_ITERATIONS):
        if chord is not None:
            step = -np.linalg.solve(chord, residual)
            if float(np.max(np.abs(step))) <= tolerance:  # NaN compares false: Newton below meets it
                return x + step
        jacobian = mass_matrix + np.diag(h * (viscous + coulomb / smoothing * (1.0 - slope**2)))
        step = -np.linalg.solve(jacobian, residual)
        largest = float(np.max(np.abs(step)))
        if not math.isfinite(largest):  # a non-finite velocity or mass matrix: no iteration can mend it
            break
        if largest <= tolerance:  # converged: a line search would only see rounding
            return x + step
        far, descent = largest > smoothing, float(residual @ step)
        start_potential = friction_potential(mass_matrix, v, x, h, friction) if far else 0.0
        alpha = 1.0
        for _ in range(LINE_SEARCH_HALVINGS):
            trial = x + alpha * step
            trial_residual, trial_norm, trial_slope = residual_at(trial)
            if (friction_potential(mass_matrix, v, trial, h, friction) <= start_potential + 1e-4 * alpha * descent) \
                    if far else (trial_norm <= (1.0 - 1e-4 * alpha) * norm):
                break
            alpha *= 0.5
        if alpha < MIN_NEWTON_FRACTION:  # the linearization is poor (saturated tanh): a majorized step descends
            x, lowered = _majorized_step(mass_matrix, v, x, h, friction)
            if not lowered:  # x is the minimiser to Φ's rounding
                return x
            residual, norm, slope = residual_at(x)
            chord = None
            continue
        x, residual, norm, slope = trial, trial_residual, trial_norm, trial_slope
        chord = jacobian if alpha == 1.0 and not far else None
    raise FrictionSolveFailed("implicit friction step did not converge")


def friction_potential(mass_matrix: np.ndarray, v: np.ndarray, x: np.ndarray, h: float, friction: Friction) -> float:
    """``Φ(x)`` of :func:`implicit_friction` (kg·m²·rad²/s², i.e. J), its log cosh in the overflow-free
    form ``|y| + log1p(e^{−2|y|}) − log 2``."""
    y = np.abs(x / friction.smoothing_velocity)
    log_cosh = y + np.log1p(np.exp(-2.0 * y)) - math.log(2.0)
    return float(0.5 * (x - v) @ mass_matrix @ (x - v) + h * np.sum(
        0.5 * friction.viscous * x**2 + friction.coulomb * friction.smoothing_velocity * log_cosh))


def _majorized_step(mass_matrix: np.ndarray, v: np.ndarray, x: np.ndarray, h: float,
                    friction: Friction) -> tuple[np.ndarray, bool]:
    """A majorize–minimize step on Φ from ``x``: ``log cosh(√u)`` is concave in ``u``, so each joint's
    friction potential lies below the quadratic that touches it at ``x_i`` with curvature
    ``w_i = η_i + μ_i tanh(x_i/v_s)/x_i`` (``η_i + μ_i/v_s`` at 0), and the minimiser of that
    majorizer, ``m = (M + h diag(w))⁻¹ M v``, has ``Φ(m) ≤ Φ(x)``: the sticking joints (large w)
    stop and the slipping ones keep their speed in one SPD solve, whatever the coupling in M.
    Then ``x + 2^k (m − x)``, k = 1 … :data:`MAJORIZED_EXTRAPOLATIONS`, while Φ keeps falling
    (the majorizer is cautious where a joint slips). Returns the point and whether Φ fell below
    ``Φ(x)`` in floating point (if not, ``x`` is the minimiser to Φ's rounding: the point is ``x``)."""
    y = x / friction.smoothing_velocity
    ratio = np.divide(np.tanh(y), y, out=np.ones_like(y), where=y != 0.0)
    weights = friction.viscous + friction.coulomb / friction.smoothing_velocity * ratio
    minimiser = np.linalg.solve(mass_matrix + np.diag(h * weights), mass_matrix @ v)
    best, value = minimiser, friction_potential(mass_matrix, v, minimiser, h, friction)
    for k in range(1, MAJORIZED_EXTRAPOLATIONS + 1):
        trial = x + 2.0**k * (minimiser - x)
        trial_value = friction_potential(mass_matrix, v, trial, h, friction)
        if not trial_value < value:
            break
        best, value = trial, trial_value
    if not value < friction_potential(mass_matrix, v, x, h, friction):
        return x, False
    return best, True


@dataclass
class PinocchioPlant:
    """The reference plant: Pinocchio's ABA (and CRBA for implicit friction) on the true model.

    With flexible joints (``drive``, see :func:`link_side`) the state is stacked ``(2, n)``: row 0
    the links ``(q, q̇)``, row 1 the rotors ``(θ, θ̇)`` (0 on rigid joints); without, one row."""

    robot: Robot  # the true robot (see Mismatch.apply), its link side with flexible joints (link_side)
    substeps: int  # per period under a held τ (a τ per substep sets its own count)
    scheme: str  # one of FRICTION_SCHEMES but auto (resolved by integration)
    dt: float  # s, the control period
    friction: Friction | None = None
    external: ExternalTable | None = None
    drive: DriveInputs | None = None  # its springs and rotors are integrated here (the rest is the loop's)
    _data: pin.Data = field(init=False, repr=False)
    _continuous: bool = field(init=False, repr=False)

    @staticmethod
    def for_run(true_robot: Robot, inputs: RunInputs) -> "PinocchioPlant":
        """The plant of one run: the true robot with the prepared friction, external torques and integration."""
        return PinocchioPlant(link_side(true_robot, inputs.drive), inputs.substeps, inputs.scheme, inputs.dt,
                              inputs.friction, inputs.external, inputs.drive)

    def __post_init__(self) -> None:
        self._data = self.robot.model.createData()
        self._continuous = self.robot.model.nq != self.robot.model.nv
        drive = self.drive if self.drive is not None and self.drive.flexible.any() else None
        self._flexible = drive
        self._link_friction, self._rotor_friction = (self.friction, None) if drive is None else \
            drive.split_friction(self.friction)
        if drive is not None:
            self._rotor_mass = np.diag(np.where(drive.flexible, drive.rotor_inertia, 1.0))  # 1: rigid, unused

    def _q(self, q: np.ndarray) -> np.ndarray:
        return self.robot.pinocchio_q(q) if self._continuous else q

    def acceleration(self, q: np.ndarray, v: np.ndarray, torque: np.ndarray, with_friction: bool = True) -> np.ndarray:
        """``q̈ = M⁻¹(q) (torque − D(q̇) − C q̇ − G)`` on the true model's links (rad/s²); ``torque``
        is the torque on the links minus the external disturbances (N·m); D acts on rigid joints only."""
        if with_friction and self._link_friction is not None:
            torque = torque - self._link_friction.torque(v)
        return pin.aba(self.robot.model, self._data, self._q(q), v, torque).copy()  # a view of data, reused

    def _rates(self, P: np.ndarray, V: np.ndarray, torque: np.ndarray, external, with_friction: bool) -> np.ndarray:
        """The accelerations of the stacked state: links (and rotors) under the delivered ``torque``
        and the ``external`` torque on the links (N·m). The spring ``s = K (θ − q) + D (θ̇ − q̇)``
        drives a flexible joint's link, ``B θ̈ = τ − s − F(θ̇)`` its rotor."""
        drive = self._flexible
        if drive is None:
            return self.acceleration(P[0], V[0], torque - external, with_friction)[None]
        spring = drive.spring_stiffness * (P[1] - P[0]) + drive.damping * (V[1] - V[0])
        rotor = torque - spring
        if with_friction and self._rotor_friction is not None:
            rotor = rotor - self._rotor_friction.torque(V[1])
        link = np.where(drive.flexible, spring - external, torque - external)
        return np.array([self.acceleration(P[0], V[0], link, with_friction), drive.inverse_rotor_inertia * rotor])

    def _friction_step(self, P: np.ndarray, V: np.ndarray, h: float) -> np.ndarray:
        """Backward-Euler friction on the stacked velocities: the links' with M(q), the rotors' with B."""
        mass_matrix = pin.crba(self.robot.model, self._data, self._q(P[0]))
        mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
        link = implicit_friction(mass_matrix, V[0], h, self._link_friction)
        if self._flexible is None:
            return link[None]
        return np.array([link, implicit_friction(self._rotor_mass, V[1], h, self._rotor_friction)])

    def _rk4(self, P, V, torque, external, h):
        half, sixth = 0.5 * h, h / 6.0
        A1 = self._rates(P, V, torque, external, True)
        V2 = V + half * A1
        A2 = self._rates(P + half * V, V2, torque, external, True)
        V3 = V + half * A2
        A3 = self._rates(P + half * V2, V3, torque, external, True)
        V4 = V + h * A3
        A4 = self._rates(P + h * V3, V4, torque, external, True)
        return P + sixth * (V + 2.0 * (V2 + V3) + V4), V + sixth * (A1 + 2.0 * (A2 + A3) + A4)

    def _imex(self, P, V, torque, external, h):
        """One ARS(2,2,2) step (see the module docstring)."""
        g, e = IMEX_GAMMA, 1.0 - 1.0 / (2.0 * IMEX_GAMMA)
        A1 = self._rates(P, V, torque, external, False)
        P2, rhs = P + g * h * V, V + g * h * A1
        V2 = self._friction_step(P2, rhs, g * h)
        A2 = self._rates(P2, V2, torque, external, False)
        P3 = P + h * (e * V + (1.0 - e) * V2)
        rhs = V + h * (e * A1 + (1.0 - e) * A2 + (1.0 - g) * (V2 - (V + g * h * A1)) / (g * h))
        return P3, self._friction_step(P3, rhs, g * h)

    def _integrate(self, P: np.ndarray, V: np.ndarray, tau: np.ndarray, t: float):
        external = self.external.at if self.external is not None else lambda _: 0.0
        torque, substeps = substep_torque(tau), self.substeps if tau.ndim == 1 else len(tau)
        start_acceleration = self._rates(P, V, torque(0), external(t), True)[0]
        h = self.dt / substeps
        step = self._imex if self.scheme == "imex" and self.friction is not None else self._rk4
        for k in range(substeps):
            P, V = step(P, V, torque(k), external(t + k * h), h)
        return P, V, start_acceleration

    def advance(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, t: float):
        """Integrate ``[t, t + dt]`` with τ held over :attr:`substeps` substeps, or τ[k] over substep k of
        ``len(τ)`` (the drive's torques, or τ repeated where :class:`ReversalSubsteps` asks for more);
        ``(q, q̇, q̈ at t)``. Rigid joints only (flexible ones: :meth:`advance_flexible`)."""
        if self._flexible is not None:
            raise ValueError("a plant with flexible joints advances with advance_flexible")
        P, V, start_acceleration = self._integrate(q[None], v[None], tau, t)
        return P[0], V[0], start_acceleration

    def advance_flexible(self, q: np.ndarray, v: np.ndarray, rotor: np.ndarray, tau: np.ndarray, t: float):
        """:meth:`advance` with the flexible joints' rotors ``rotor = (θ, θ̇)`` ((2, n), rad, rad/s):
        ``(q, q̇, rotor, q̈ at t)`` at ``t + dt``."""
        P, V, start_acceleration = self._integrate(np.array([q, rotor[0]]), np.array([v, rotor[1]]), tau, t)
        return P[0], V[0], np.array([P[1], V[1]]), start_acceleration


def link_side(robot: Robot, drive: DriveInputs | None) -> Robot:
    """The robot the links see: ``robot`` with armature 0 on the flexible joints of ``drive`` (their
    rotor inertia sits on the rotor side); ``robot`` itself without flexible joints."""
    if drive is None or not drive.flexible.any():
        return robot
    model = pin.Model(robot.model)
    model.armature = np.where(drive.flexible, 0.0, robot.armature)
    return replace(robot, model=model, armature=np.array(model.armature))


def substep_torque(tau: np.ndarray):
    """``k -> the torque of substep k``: τ held (shape (n,)) or τ[k] (shape (substeps, n))."""
    return (lambda k: tau) if tau.ndim == 1 else tau.__getitem__


def _inverse_mass_diagonal(robot: Robot, configurations: np.ndarray) -> np.ndarray:
    """Largest ``(M⁻¹)_ii`` over ``configurations`` ((m, n) or (n,), rad), per joint."""
    data, largest = robot.model.createData(), np.zeros(robot.dof)
    for q in np.atleast_2d(configurations):
        mass_matrix = pin.crba(robot.model, data, robot.pinocchio_q(q))
        mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
        largest = np.maximum(largest, np.diag(np.linalg.inv(mass_matrix)))
    return largest


def _modes(robot: Robot, configurations: np.ndarray, drive: DriveInputs | None) -> tuple[np.ndarray, np.ndarray]:
    """``(friction inverse mass, spring rate)`` per joint: ``(M⁻¹)_ii`` of ``robot``'s link side at
    the worst of ``configurations`` where friction acts on the link, ``1/B`` where it acts on a
    flexible joint's rotor; and the spring–damper mode's largest rate (1/s, 0 on rigid joints),
    ``max(ω, λ_D)`` with ``ω² = K (1/B + (M⁻¹)_ii)``, ``λ_D = D (1/B + (M⁻¹)_ii)`` (the two-mass
    oscillator's eigenvalues have modulus ω underdamped, at most λ_D overdamped)."""
    inverse_mass = _inverse_mass_diagonal(link_side(robot, drive), configurations)
    if drive is None or not drive.flexible.any():
        return inverse_mass, np.zeros(robot.dof)
    compliance = drive.inverse_rotor_inertia + inverse_mass
    spring = np.where(drive.flexible, np.maximum(np.sqrt(drive.spring_stiffness * compliance),
                                                 drive.damping * compliance), 0.0)
    return np.where(drive.flexible, drive.inverse_rotor_inertia, inverse_mass), spring


def explicit_substeps(robot: Robot, friction: Friction | None, configurations: np.ndarray, dt: float,
                      drive: DriveInputs | None = None, modes: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """RK4 substeps per period with friction explicit: ``|λ| h ≤ 0.25`` for ``λ = (η_v + μ_c/v_s)(M⁻¹)_ii``
    at the worst of ``configurations`` (a light wrist gets lighter as the arm moves), ``1/B`` in
    place of ``(M⁻¹)_ii`` on a flexible joint's rotor, and for the spring modes of ``drive``
    (:func:`_modes`; RK4 takes ``(ωh)⁶/72`` of a resolved oscillation's energy per step: 3e-6 at 0.25).
    ``modes``: :func:`_modes` of these arguments, where the caller has them already."""
    inverse_mass, spring = modes or _modes(robot, configurations, drive)
    rate = float(np.max(spring))
    if friction is not None:
        rate = max(rate, float(np.max(friction.stiffness() * inverse_mass)))
    return max(1, math.ceil(rate * dt / EXPLICIT_STIFFNESS_TARGET))


def imex_substeps(robot: Robot, friction: Friction | None, configurations: np.ndarray, dt: float,
                  drive: DriveInputs | None = None, modes: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """Substeps per period with implicit friction, from the friction modes that stay stiff and the
    spring modes of ``drive``.

    Per joint, two friction modes: sticking, ``λ_i = (η_v + μ_c/v_s)(M⁻¹)_ii`` (the slope at q̇ = 0),
    and slipping, ``λ_i = η_v (M⁻¹)_ii`` (the tanh is flat); on a flexible joint the friction acts on
    the rotor, ``1/B`` in place of ``(M⁻¹)_ii``. A mode with ``λ_i dt ≥ 30`` is slaved
    at the control period (it settles within a substep; the L-stable implicit stage puts it on its
    slow manifold), so it sets no step. The others are resolved (the slipping mode too: counting
    only the sticking one gave the Allegro hand one substep, and a velocity that alternated sign
    between stages so that the recorded q̇ = 5.1 rad/s while q moved at 0.018 rad/s):
    ``λ_i h ≤ 1`` (at ``λh ≈ 1``, one step per 3 ms period moved the torque's high-frequency RMS
    by 5 % on the Section 7 arm; at 0.5, by 0.3 %). This is every period's count; a period where a
    joint reverses takes more (:class:`ReversalSubsteps`, the module docstring says why).

    The springs are explicit (the spring mode is the physics the drive adds, so it is resolved, never
    slaved): ``rate · h ≤ 0.1`` (:data:`SPRING_IMEX_TARGET`, :func:`_modes`). ARS(2,2,2)'s explicit
    part is second order and grows an undamped oscillation by ``(ωh)⁴/8`` per step, 0.08 % per
    spring period at 0.1; the rotor's friction and the joint damping D take more than that out.
    ``modes``: :func:`_modes` of these arguments, where the caller has them already.
    """
    inverse_mass, spring = modes or _modes(robot, configurations, drive)
    count = max(1, math.ceil(float(np.max(spring)) * dt / SPRING_IMEX_TARGET))
    if friction is None:
        return count
    inverse_mass = inverse_mass * dt
    rates = np.concatenate([np.ravel(friction.stiffness() * inverse_mass), np.ravel(friction.viscous * inverse_mass)])
    resolved = rates[rates < IMEX_SLAVED_RATE]
    return max(count, math.ceil(float(resolved.max()) / IMEX_RATE_TARGET)) if resolved.size else count


@dataclass(frozen=True)
class ReversalSubsteps:
    """The substeps of one ``imex`` period: more than the run's count where a joint reverses.

    A resolved friction mode's rate is ``λ_i(q̇) = (η_i + μ_i sech²(q̇_i/v_s)/v_s) m_i`` (``m_i``: the
    friction inverse mass of :func:`imex_substeps`): its sticking value at ``q̇_i = 0`` sets the
    run's count at ``λh ≤ 1``; within a few v_s it falls to the slipping one. Near a reversal,
    second order at ``λh ≈ 1`` is coarse (the stage velocities miss the exact ones by a part of v_s,
    and the friction's slope μ/v_s turns that into a spike of the true q̈), so there the period
    takes ``λ_i(q̇) h ≤ 0.25`` (:data:`REVERSAL_RATE_TARGET`), with ``sech² y ≤ 1/(1 + y²)`` at the
    slowest speed the period is expected to pass: 0 if the velocity extrapolated one period ahead,
    ``2u_k − u_{k−1}``, has the other sign, else the smaller of the two speeds. ``u`` is the
    velocity the friction acts on: the link's, the rotor's on a flexible joint. Modes slaved at the
    period (``λ dt ≥ 30``) set no count. The native loop runs the same operations in the same order
    in C, so both plants take the same substeps.
    """

    floor: int  # the run's substeps (imex_substeps): never fewer
    viscous: np.ndarray  # (n,) η_i m_i dt / target, 0 on a slaved joint
    coulomb: np.ndarray  # (n,) μ_i m_i dt / (v_s target), 0 on a slaved joint
    smoothing: float  # v_s, rad/s

    def count(self, velocity: np.ndarray, previous: np.ndarray) -> int:
        """Substeps of the period that starts at friction velocity ``velocity`` (rad/s), ``previous``
        at the last period's start (the first period: ``velocity`` itself). A NaN adds none."""
        ahead = 2.0 * velocity - previous
        slowest = np.where(velocity * ahead <= 0.0, 0.0, np.minimum(np.abs(velocity), np.abs(ahead)))
        ratio = slowest / self.smoothing
        rate = self.viscous + self.coulomb / (1.0 + ratio * ratio)
        return max(self.floor, math.ceil(float(np.max(rate, initial=0.0, where=rate > 0.0))))


def reversal_substeps(robot: Robot, friction: Friction | None, configurations: np.ndarray, dt: float, floor: int,
                      drive: DriveInputs | None = None,
                      modes: tuple[np.ndarray, np.ndarray] | None = None) -> ReversalSubsteps | None:
    """:class:`ReversalSubsteps` of an ``imex`` run with ``floor`` substeps per period (the other
    arguments as :func:`imex_substeps`); None without friction."""
    if friction is None:
        return None
    inverse_mass = (modes or _modes(robot, configurations, drive))[0]
    resolved = friction.stiffness() * inverse_mass * dt < IMEX_SLAVED_RATE
    scale = np.where(resolved, inverse_mass * (dt / REVERSAL_RATE_TARGET), 0.0)
    return ReversalSubsteps(floor, friction.viscous * scale, friction.coulomb / friction.smoothing_velocity * scale,
                            friction.smoothing_velocity)


def integration(robot: Robot, friction: Friction | None, configurations: np.ndarray, dt: float,
                scheme: str = "auto", substeps: int | None = None, drive: DriveInputs | None = None,
                modes: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[str, int]:
    """``(scheme, substeps)`` for a run whose configurations include ``configurations`` ((m, n), rad):
    ``auto`` takes ``explicit`` RK4 where its substeps are no more than the ``imex`` scheme's
    (friction not stiff: fourth order, no Newton), else ``imex``; ``substeps`` (from the scenario)
    overrides the automatic count. ``robot`` is the true robot; with flexible joints in ``drive``
    the rules see its link side (:func:`link_side`), the rotors and the springs. An unknown
    ``scheme`` raises :class:`fdo_pin.errors.FdoPinError`. ``modes``: :func:`_modes` of these
    arguments, where the caller has them already."""
    if scheme not in FRICTION_SCHEMES:
        raise FdoPinError("friction_scheme", f"{scheme!r} is not one of {', '.join(FRICTION_SCHEMES)}")
    if modes is None and (scheme == "auto" or not substeps):
        modes = _modes(robot, configurations, drive)  # once: M⁻¹ per q
    if scheme == "auto":
        explicit = explicit_substeps(robot, friction, configurations, dt, drive, modes)
        scheme = "explicit" if explicit <= imex_substeps(robot, friction, configurations, dt, drive, modes) else "imex"
    automatic = imex_substeps if scheme == "imex" else explicit_substeps
    return scheme, substeps or automatic(robot, friction, configurations, dt, drive, modes)
