"""The closed loop: a controller step, a true plant, and sinks that receive every sample.

Per control sample k (t_k = k·dt):

1. measure: q, q̇ of the plant (the rotor's θ, θ̇ on flexible joints with the encoder on the
   rotor), plus seeded noise and encoder quantization, if any, through the drive's feedback
   (:meth:`fdo_pin.sim.drive.Drive.measure`); a NaN or Inf measurement stops the run;
2. control: ``τ_k, state_{k+1}, diagnostics, status = step(q, q̇, q_ref, q̇_ref, q̈_ref, state_k, params)``;
   a non-zero status (non-finite input or command) or a non-finite torque stops the run, and that
   torque is never applied;
3. record: q, q̇, τ, the diagnostics and the true lumped disturbance ``T_d = q̈_true − f0 − b0 τ``
   (rad/s², docs/method.md §1), from the plant's acceleration at t_k and the nominal model;
4. plant: integrate ``[t_k, t_{k+1}]`` with τ_k held, or with the torque the drive delivers over
   each substep (latency, current loop, torque noise: :meth:`fdo_pin.sim.drive.Drive.substep_torques`),
   flexible joints' rotors included (:mod:`fdo_pin.sim.plant`).

Plants (``PLANTS``): ``native`` runs all four steps in compiled C (:mod:`fdo_pin.sim.native`), the
others run them here in Python around a :class:`~fdo_pin.sim.plant.Plant`: ``pinocchio`` (the
reference) and ``mujoco`` (an independent engine; it has no flexible joints). Every plant runs
the drive of ``[hardware]`` (:mod:`fdo_pin.model.hardware`). All take their inputs from
:func:`fdo_pin.sim.plant.prepare_run` and write the same arrays, so they can be compared exactly.

The run goes in segments of :data:`SEGMENT_S` simulated seconds: after each, the new samples go to
the sinks in one chunk (``write(t, samples)``, arrays of B rows), a ``progress`` callback hears how
far the run is, and Ctrl-C is seen. The simulator knows nothing about logging: a sink gets
``begin``, ``write`` per chunk and ``end`` (also on failure, with the reason).
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pinocchio as pin

from ..control.controllers import Controller
from ..control.controllers.base import STATUS_OK, STATUS_TEXT
from ..errors import FdoPinError, RunStopped
from ..model.robot import Robot
from ..signals import Signal
from .drive import Drive
from .plant import (
    FrictionSolveFailed,
    PinocchioPlant,
    Plant,
    RunInputs,
    Trace,
    prepare_run,
)
from .scenarios import Scenario

SLOW_SUBSTEPS = 100  # substeps per period above which a Python plant warns that it will be slow
SEGMENT_S = 0.25  # simulated seconds between sink chunks and progress reports
PLANTS = ("native", "pinocchio", "mujoco")
PLANT_SIGNALS = ("q", "v", "q_ref", "v_ref", "a_ref", "tau", "td")  # then the controller's diagnostics


def plant_friction_scheme(plant: str, requested: str = "auto") -> str:
    """The friction scheme ``plant`` integrates with: MuJoCo's RK4 takes friction explicitly
    (:mod:`fdo_pin.sim.mujoco_plant`), so it runs ``explicit`` and refuses ``imex``; the native and
    pinocchio plants run what is requested (:func:`fdo_pin.sim.plant.integration`)."""
    if plant == "mujoco":
        if requested == "imex":
            raise FdoPinError("friction_scheme", "the mujoco plant integrates friction explicitly (its RK4); "
                                                 "imex runs on the native and pinocchio plants")
        return "explicit"
    return requested


@dataclass
class RunInfo:
    """What a sink needs to know before the first sample."""

    robot: Robot
    controller: str
    scenario: Scenario
    parameters: dict[str, list[float]]
    substeps: int
    backend: str
    plant: str = "pinocchio"
    friction_scheme: str = "auto"
    diagnostics: tuple[Signal, ...] = ()  # what the controller publishes (Controller.diagnostics)
    start_time_ns: int = 0  # UTC wall-clock time at the run's start, ns since the Unix epoch (the logs' time origin)

    @property
    def signals(self) -> tuple[str, ...]:
        """Every recorded signal: the plant's, then the controller's diagnostics."""
        return PLANT_SIGNALS + tuple(signal.name for signal in self.diagnostics)


class Sink(Protocol):
    """Where a run's samples go (memory, MCAP, rerun): begin, chunks of samples, end."""

    def begin(self, info: RunInfo) -> None:
        """Before the first sample: what the run is and which signals it records."""
        ...

    def write(self, t: np.ndarray, samples: dict[str, np.ndarray]) -> None:
        """Consecutive samples: times (B,) s and each signal (B, n)."""
        ...

    def end(self, status: str) -> None:
        """After the last sample (always, also when the run stopped): ``complete``, ``stopped: …`` or
        ``incomplete: …``."""
        ...


@dataclass
class MemorySink:
    """Keeps every sample in preallocated arrays (the in-process record of a run): ``signals`` holds
    :attr:`RunInfo.signals`, allocated when the run begins."""

    steps: int
    dof: int
    t: np.ndarray = field(init=False)
    signals: dict[str, np.ndarray] = field(init=False, default_factory=dict)
    count: int = 0
    status: str = "running"

    def __post_init__(self) -> None:
        self.t = np.full(self.steps, np.nan)

    def begin(self, info: RunInfo) -> None:
        self.info = info
        self.signals = {name: np.full((self.steps, self.dof), np.nan) for name in info.signals}

    def write(self, t: np.ndarray, samples: dict[str, np.ndarray]) -> None:
        stop = self.count + t.size
        self.t[self.count : stop] = t
        for name, values in samples.items():
            self.signals[name][self.count : stop] = values
        self.count = stop

    def end(self, status: str) -> None:
        self.status = status
        self.t = self.t[: self.count]
        self.signals = {name: values[: self.count] for name, values in self.signals.items()}


StepFunction = Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, int]]
Progress = Callable[[int, int], None]  # (samples done, samples in the run)


def casadi_step(controller: Controller) -> StepFunction:
    """The controller step through CasADi's SX virtual machine: numpy in, ``(τ, state, diagnostics,
    status)`` out."""
    function = controller.step

    def call(q, v, q_ref, v_ref, a_ref, state, params):
        tau, state_next, diagnostics, status = function(q, v, q_ref, v_ref, a_ref, state, params)
        return (np.asarray(tau).ravel(), np.asarray(state_next).ravel(), np.asarray(diagnostics).ravel(),
                int(status))

    return call


def split_diagnostics(controller: Controller, diagnostics: np.ndarray) -> dict[str, np.ndarray]:
    """``name -> n values`` (or ``(B, n)`` for a block of rows) for the blocks of a step's diagnostics
    output (:attr:`Controller.diagnostics`)."""
    n = controller.dof
    return {signal.name: diagnostics[..., i * n : (i + 1) * n] for i, signal in enumerate(controller.diagnostics)}


def _measurement_fault(t: float, joint: str) -> RunStopped:
    return RunStopped(f"measured state is not finite at t = {t:.4f} s (joint {joint!r})")


def _step_fault(t: float, code: int) -> RunStopped:
    return RunStopped(f"controller step failed at t = {t:.4f} s: {STATUS_TEXT.get(code, code)}; "
                      "its torque was not applied")


def _friction_fault(t: float) -> RunStopped:
    return RunStopped(f"implicit friction step did not converge at t = {t:.4f} s")


def _torque_fault(t: float, joint: str) -> RunStopped:
    return RunStopped(f"controller returned a non-finite torque at t = {t:.4f} s (joint {joint!r}); it was not applied")


class _PythonLoop:
    """Steps 1–4 in Python around a :class:`Plant`; :meth:`advance` runs samples up to ``end``."""

    def __init__(self, nominal: Robot, plant: Plant, step: StepFunction, inputs: RunInputs, params: np.ndarray,
                 q0: np.ndarray, v0: np.ndarray, state0: np.ndarray, diagnostics_size: int) -> None:
        self.nominal, self.plant, self.step, self.inputs, self.params = nominal, plant, step, inputs, params
        self.q, self.v, self.state = q0, v0, state0
        self.trace = Trace(inputs.times.size, nominal.dof, diagnostics_size)
        self.drive = None if inputs.drive is None else Drive(inputs.drive, inputs.dt, q0, v0)
        self._previous = np.array(v0, dtype=float)  # the friction velocity at the last period's start (ReversalSubsteps)
        self.done = 0
        self._data = nominal.model.createData()
        self._continuous = nominal.model.nq != nominal.model.nv

    def advance(self, end: int) -> None:
        inputs, trace, names = self.inputs, self.trace, self.nominal.joint_names
        q, v, state = self.q, self.v, self.state
        for k in range(self.done, end):
            t = inputs.times[k]
            q_measured, v_measured = (q, v) if self.drive is None else self.drive.sensed(q, v)
            if inputs.noise is not None:
                q_measured, v_measured = q_measured + inputs.noise[k, 0], v_measured + inputs.noise[k, 1]
            if self.drive is not None:
                q_measured, v_measured = self.drive.measure(k, q_measured, v_measured)
            elif inputs.quantum > 0:
                q_measured = np.round(q_measured / inputs.quantum) * inputs.quantum
            if not math.isfinite(q_measured.sum() + v_measured.sum()):  # a NaN or ±inf anywhere
                self.done = k
                raise _measurement_fault(t, names[int(np.flatnonzero(~(np.isfinite(q_measured) & np.isfinite(v_measured)))[0])])
            tau, state_next, diagnostics, code = self.step(q_measured, v_measured, inputs.q_ref[k], inputs.v_ref[k],
                                                           inputs.a_ref[k], state, self.params)
            if code != STATUS_OK:
                self.done = k
                raise _step_fault(t, code)
            if not math.isfinite(tau.sum()):
                self.done = k
                raise _torque_fault(t, names[int(np.flatnonzero(~np.isfinite(tau))[0])])
            state = state_next.copy()
            substeps = inputs.substeps
            if inputs.reversal is not None:  # the velocity friction acts on: the rotor's on a flexible joint
                rotor = None if self.drive is None else self.drive.rotor
                velocity = v if rotor is None else np.where(inputs.drive.flexible, rotor[1], v)
                substeps, self._previous = inputs.reversal.count(velocity, self._previous), velocity
            try:
                if self.drive is not None:
                    applied = self.drive.substep_torques(k, tau, substeps)
                else:
                    applied = tau if substeps == inputs.substeps else np.broadcast_to(tau, (substeps, tau.size))
                if self.drive is not None and self.drive.rotor is not None:
                    q_next, v_next, self.drive.rotor, acceleration = self.plant.advance_flexible(
                        q, v, self.drive.rotor, applied, t)
                else:
                    q_next, v_next, acceleration = self.plant.advance(q, v, applied, t)
            except FrictionSolveFailed:
                self.done = k
                raise _friction_fault(t) from None
            q_pin = self.nominal.pinocchio_q(q) if self._continuous else q
            trace.q[k], trace.v[k], trace.tau[k], trace.diagnostics[k] = q, v, tau, diagnostics
            trace.td[k] = acceleration - pin.aba(self.nominal.model, self._data, q_pin, v, tau)
            q, v = q_next, v_next
            self.q, self.v, self.state, self.done = q, v, state, k + 1


class _NativeLoop:
    """Steps 1–4 in C (:class:`fdo_pin.sim.native.NativeRun`)."""

    def __init__(self, nominal: Robot, controller: Controller, inputs: RunInputs, params: np.ndarray,
                 q0: np.ndarray, v0: np.ndarray, state0: np.ndarray) -> None:
        from .native import (
            FAULT_FRICTION,
            FAULT_MEASUREMENT,
            FAULT_STEP,
            FAULT_TORQUE,
            NativeRun,
            native_library,
        )

        self._faults = {FAULT_MEASUREMENT: lambda t, d: _measurement_fault(t, nominal.joint_names[d]),
                        FAULT_STEP: _step_fault,
                        FAULT_TORQUE: lambda t, d: _torque_fault(t, nominal.joint_names[d]),
                        FAULT_FRICTION: lambda t, d: _friction_fault(t)}
        self._native = NativeRun(native_library(nominal, controller), params, inputs, q0, v0, state0)
        self.trace, self.inputs, self.nominal = self._native.record, inputs, nominal

    @property
    def done(self) -> int:
        return self._native.done

    def advance(self, end: int) -> None:
        fault, detail = self._native.advance(end)
        if fault:
            t = self.inputs.times[self.done]
            raise self._faults[fault](t, detail)


def _plant(name: str, true_robot: Robot, inputs: RunInputs) -> Plant:
    if name == "mujoco":
        from .mujoco_plant import MujocoPlant

        return MujocoPlant.for_run(true_robot, inputs)
    return PinocchioPlant.for_run(true_robot, inputs)


def choose_plant(requested: str) -> tuple[str, str | None]:
    """``(plant, note)``: ``native`` without a C compiler falls back to ``pinocchio`` with a one-line
    ``note``; ``mujoco`` without the ``mujoco`` package is refused (:class:`FdoPinError`)."""
    if requested not in PLANTS:
        raise FdoPinError(requested, f"unknown plant; choose from {', '.join(PLANTS)}")
    if requested == "native":
        from ..deploy.compile import CompilerMissing, find_compiler

        try:
            find_compiler()
        except CompilerMissing as missing:
            return "pinocchio", f"{missing.problem.split(';')[0]}; using the pinocchio plant instead"
    if requested == "mujoco" and importlib.util.find_spec("mujoco") is None:
        raise FdoPinError("--plant mujoco", "needs the mujoco package: pip install 'fdo-pin[mujoco]' "
                                            "(from a source tree: pip install -e '.[mujoco]')")
    return requested, None


def simulate(
    nominal: Robot,
    controller: Controller,
    values: dict[str, np.ndarray],
    scenario: Scenario,
    sinks: list[Sink],
    step_function: StepFunction | None = None,
    backend: str = "casadi",
    plant: str = "pinocchio",
    friction_scheme: str = "auto",
    progress: Progress | None = None,
) -> float:
    """Run ``scenario`` in closed loop with ``controller`` (checked parameter ``values``) on ``plant``.

    ``step_function`` and ``backend`` choose the controller step of the Python plants (the native
    plant always runs the compiled step; ``controller`` must then have been built with
    ``function_name=controller_prefix(...)``). ``friction_scheme`` is ``auto``, ``imex`` (implicit
    friction) or ``explicit`` (:func:`fdo_pin.sim.plant.integration`; :func:`plant_friction_scheme`).
    Returns the wall time (s). Raises :class:`RunStopped` (see there), after every sink has been
    ended with the reason.
    """
    true_robot = scenario.mismatch.apply(nominal)
    inputs = prepare_run(true_robot, scenario, plant_friction_scheme(plant, friction_scheme))
    params = controller.layout.pack(values)
    q0, v0 = scenario.q0.astype(float).copy(), scenario.v0.astype(float).copy()
    state0 = controller.initial_state(v0, values)
    if plant == "native":
        loop = _NativeLoop(nominal, controller, inputs, params, q0, v0, state0)
        backend = "compiled"
    else:
        if inputs.substeps > SLOW_SUBSTEPS:
            warnings.warn(f"stiff friction: {inputs.substeps} RK4 substeps per control period on the {plant} plant; "
                          "the run will be slow", stacklevel=2)
        loop = _PythonLoop(nominal, _plant(plant, true_robot, inputs), step_function or casadi_step(controller),
                           inputs, params, q0, v0, state0, len(controller.diagnostics) * controller.dof)

    info = RunInfo(nominal, controller.name, scenario, controller.layout.unpack(params), inputs.substeps, backend,
                   plant, inputs.scheme, controller.diagnostics, time.time_ns())
    for sink in sinks:
        sink.begin(info)
    steps = inputs.times.size
    segment = max(1, int(round(SEGMENT_S / scenario.dt)))
    written = 0
    started = time.perf_counter()
    with ending(sinks):
        for end in range(segment, steps + segment, segment):
            try:
                loop.advance(min(end, steps))
            finally:
                written = _write(sinks, controller, inputs, loop.trace, written, loop.done)
            if progress is not None:
                progress(loop.done, steps)
    return time.perf_counter() - started


@contextlib.contextmanager
def ending(sinks: list[Sink]):
    """Every sink is ended however the block leaves: ``complete``, ``stopped: …`` (a
    :class:`RunStopped`, raised on) or ``incomplete: …`` (Ctrl-C or a bug, raised on)."""
    status = "complete"
    try:
        yield
    except RunStopped as stopped:
        status = f"stopped: {stopped}"
        raise
    except BaseException as error:
        status = f"incomplete: {type(error).__name__}"
        raise
    finally:
        for sink in sinks:
            sink.end(status)


def _write(sinks: list[Sink], controller: Controller, inputs: RunInputs, trace, start: int, stop: int) -> int:
    """Hand samples ``start .. stop − 1`` to every sink in one chunk; returns ``stop``."""
    if stop > start:
        rows = slice(start, stop)
        samples = {"q": trace.q[rows], "v": trace.v[rows], "q_ref": inputs.q_ref[rows], "v_ref": inputs.v_ref[rows],
                   "a_ref": inputs.a_ref[rows], "tau": trace.tau[rows], "td": trace.td[rows],
                   **split_diagnostics(controller, trace.diagnostics[rows])}
        for sink in sinks:
            sink.write(inputs.times[rows], samples)
    return stop
