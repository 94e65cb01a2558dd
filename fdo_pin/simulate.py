"""The closed loop: a controller step, a true plant, and a sink that receives every sample.

Per control sample k (t_k = k·dt):

1. measure: q, q̇ of the plant (plus seeded noise and encoder quantization, if any);
   a NaN or Inf measurement stops the run;
2. control: ``τ_k, state_{k+1}, diagnostics, status = step(q, q̇, q_ref, q̇_ref, q̈_ref, state_k, params)``;
   a non-zero status (non-finite input or command) or a non-finite torque stops the run, and that
   torque is never applied;
3. plant: RK4 over ``[t_k, t_{k+1}]`` with τ_k held;
4. record: the sample goes to the sink. The true lumped disturbance ``T_d = q̈_true − f0 − b0 τ``
   (rad/s², equations.md §1) is computed from the plant's acceleration at t_k and the nominal model.

The simulator knows nothing about logging: a sink gets ``begin``, one ``write`` per sample and
``end`` (also on failure, with the reason).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pinocchio as pin

from .controllers import Controller
from .controllers.base import STATUS_OK, STATUS_TEXT
from .plant import Plant, automatic_substeps
from .robot import Robot
from .scenarios import Scenario

SLOW_SUBSTEPS = 100
SIGNALS = ("q", "v", "q_ref", "v_ref", "a_ref", "tau", "tau_command", "s", "omega", "td", "weight_norm")


class RunStopped(Exception):
    """The run was stopped by a non-finite measurement or torque."""


@dataclass
class RunInfo:
    """What a sink needs to know before the first sample."""

    robot: Robot
    controller: str
    scenario: Scenario
    parameters: dict[str, list[float]]
    substeps: int
    backend: str


class Sink(Protocol):
    def begin(self, info: RunInfo) -> None: ...

    def write(self, t: float, sample: dict[str, np.ndarray]) -> None: ...

    def end(self, status: str) -> None: ...


@dataclass
class MemorySink:
    """Keeps every sample in preallocated arrays (the in-process record of a run)."""

    steps: int
    dof: int
    t: np.ndarray = field(init=False)
    signals: dict[str, np.ndarray] = field(init=False)
    count: int = 0
    status: str = "running"

    def __post_init__(self) -> None:
        self.t = np.full(self.steps, np.nan)
        self.signals = {name: np.full((self.steps, self.dof), np.nan) for name in SIGNALS}

    def begin(self, info: RunInfo) -> None:
        self.info = info

    def write(self, t: float, sample: dict[str, np.ndarray]) -> None:
        self.t[self.count] = t
        for name, value in sample.items():
            self.signals[name][self.count] = value
        self.count += 1

    def end(self, status: str) -> None:
        self.status = status
        self.t = self.t[: self.count]
        self.signals = {name: values[: self.count] for name, values in self.signals.items()}


StepFunction = Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, int]]


def casadi_step(controller: Controller) -> StepFunction:
    """The controller step through CasADi's SX virtual machine: numpy in, ``(τ, state, diagnostics,
    status)`` out."""
    function = controller.step

    def call(q, v, q_ref, v_ref, a_ref, state, params):
        tau, state_next, diagnostics, status = function(q, v, q_ref, v_ref, a_ref, state, params)
        return (np.asarray(tau).ravel(), np.asarray(state_next).ravel(), np.asarray(diagnostics).ravel(),
                int(status))

    return call


# What the record holds for a signal the controller does not publish: s is NaN without a sliding
# surface, Ω and the weight norms are zero without an observer.
ABSENT_DIAGNOSTICS = {"s": np.nan, "omega": 0.0, "weight_norm": 0.0}


def split_diagnostics(controller: Controller, diagnostics: np.ndarray) -> dict[str, np.ndarray]:
    """``name -> n values`` for the blocks of a step's diagnostics output (:attr:`Controller.diagnostics`),
    with :data:`ABSENT_DIAGNOSTICS` for the recorded signals the controller does not publish."""
    n = controller.dof
    out = {name: np.full(n, value) for name, value in ABSENT_DIAGNOSTICS.items()}
    out.update({signal.name: diagnostics[i * n : (i + 1) * n] for i, signal in enumerate(controller.diagnostics)})
    return out


def simulate(
    nominal: Robot,
    controller: Controller,
    values: dict[str, np.ndarray],
    scenario: Scenario,
    sinks: list[Sink],
    step_function: StepFunction | None = None,
    backend: str = "casadi",
) -> float:
    """Run ``scenario`` in closed loop with ``controller`` (checked parameter ``values``).

    Returns the wall time (s). Raises :class:`RunStopped` on a non-finite state or torque, after
    every sink has been ended with the reason.
    """
    n = nominal.dof
    true_robot = scenario.mismatch.apply(nominal)
    substeps = scenario.substeps or automatic_substeps(true_robot, scenario.friction, scenario.q0, scenario.dt)
    if substeps > SLOW_SUBSTEPS:
        warnings.warn(f"stiff friction: {substeps} RK4 substeps per control period; the run will be slow",
                      stacklevel=2)
    plant = Plant(true_robot, scenario.friction, scenario.external, substeps)
    step = step_function or casadi_step(controller)
    params = controller.layout.pack(values)
    times = np.arange(scenario.steps + 1) * scenario.dt  # samples 0..N: t = duration is recorded
    q_ref, v_ref, a_ref = scenario.trajectory.evaluate(times)
    nominal_data = nominal.model.createData()
    continuous = nominal.model.nq != nominal.model.nv
    rng = np.random.default_rng(scenario.noise.seed) if scenario.noise else None

    info = RunInfo(nominal, controller.name, scenario, controller.layout.unpack(params), substeps, backend)
    for sink in sinks:
        sink.begin(info)
    q, v = scenario.q0.astype(float).copy(), scenario.v0.astype(float).copy()
    state = controller.initial_state(v, values)
    status = "complete"
    started = time.perf_counter()
    try:
        for k in range(times.size):
            t = times[k]
            q_measured, v_measured = q, v
            if rng is not None:
                q_measured = q + rng.normal(0.0, scenario.noise.position_std, n)
                v_measured = v + rng.normal(0.0, scenario.noise.velocity_std, n)
            if scenario.quantization is not None:
                resolution = scenario.quantization.position_resolution
                q_measured = np.round(q_measured / resolution) * resolution
            if not math.isfinite(q_measured.sum() + v_measured.sum()):  # a NaN or ±inf anywhere
                bad = int(np.flatnonzero(~(np.isfinite(q_measured) & np.isfinite(v_measured)))[0])
                raise RunStopped(f"measured state is not finite at t = {t:.4f} s (joint {nominal.joint_names[bad]!r})")
            tau, state, diagnostics, code = step(q_measured, v_measured, q_ref[k], v_ref[k], a_ref[k], state, params)
            if code != STATUS_OK:
                raise RunStopped(f"controller step failed at t = {t:.4f} s: {STATUS_TEXT.get(code, code)}; "
                                 "its torque was not applied")
            if not math.isfinite(tau.sum()):
                bad = int(np.flatnonzero(~np.isfinite(tau))[0])
                raise RunStopped(
                    f"controller returned a non-finite torque at t = {t:.4f} s (joint {nominal.joint_names[bad]!r}); "
                    "it was not applied"
                )
            q_next, v_next, acceleration = plant.advance(q, v, tau, t, scenario.dt)
            q_pin = nominal.pinocchio_q(q) if continuous else q
            nominal_acceleration = pin.aba(nominal.model, nominal_data, q_pin, v, tau)
            sample = {
                "q": q, "v": v, "q_ref": q_ref[k], "v_ref": v_ref[k], "a_ref": a_ref[k], "tau": tau,
                "td": acceleration - nominal_acceleration, **split_diagnostics(controller, diagnostics),
            }
            for sink in sinks:
                sink.write(t, sample)
            q, v = q_next, v_next
    except RunStopped as stopped:
        status = f"stopped: {stopped}"
        raise
    except BaseException as error:  # Ctrl-C or a bug: the sinks still close, marked incomplete
        status = f"incomplete: {type(error).__name__}"
        raise
    finally:
        for sink in sinks:
            sink.end(status)
    return time.perf_counter() - started
