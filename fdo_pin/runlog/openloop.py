"""Open loop: a controller and its observer run over a recorded bag instead of a plant.

Before the arm moves under a controller, run it on the arm's own data: the joint states of a ROS 2
bag (:mod:`fdo_pin.runlog.bag`, mapped by name to the URDF's joint order) go through the controller
step sample by sample, nothing is sent anywhere, and the log shows what the controller would have
commanded beside what the arm was given. Per recorded sample k:

1. inputs: the recorded q_k, q̇_k, and the reference: by default the recording itself,
   ``q_ref = q``, ``q̇_ref = q̇``, ``q̈_ref`` = the recorded q̇ differenced
   (:class:`~fdo_pin.sim.trajectories.Recorded`), so the law's feedback is zero (e = ė = 0) and what
   is left is the model and the observer; or another JointState topic of the bag (the trajectory
   the arm was asked to follow), interpolated at the samples' times, and the feedback acts on the
   arm's recorded tracking error;
2. control: ``τ_ctrl,k, diagnostics, status = step(q_k, q̇_k, q_ref,k, q̇_ref,k, q̈_ref,k, state_k)``
   (the CasADi step, the reference the generated C is tested against); a non-zero status stops the
   run (:class:`~fdo_pin.sim.simulate.RunStopped`);
3. observer: the state advances with the **recorded effort** τ_k, the torque the arm was actually
   given (:attr:`~fdo_pin.control.controllers.Controller.observe`), not with τ_ctrl,k, which never
   reached it. Advanced with its own torque along a reference that is the recording, the FDO would
   see f0 + b0 τ_ctrl = q̈_ref − Ω, the motion it was asked for, and estimate nothing;
4. record: q, q̇, the reference, τ = the recorded effort (``/joint_states`` effort), the lumped
   disturbance ``T_d = q̈ − f0 − b0 τ`` as the simulator defines it (docs/method.md §1, with q̈ the
   recorded q̇ differenced), the controller's diagnostics (``Ω``, ``τ_cmd``, ...) and τ_ctrl
   (:data:`CONTROLLER_TORQUE`).

So where the nominal model is the arm's, T_d is what moved the arm beyond the recorded effort (an
unmodelled load, friction the model lacks) and Ω should follow it, and with the recorded reference
τ_ctrl ≈ τ + M0 (T_d − Ω): the commanded torque differs from the recorded one by what the observer
has not yet explained.

The control period h is the bag's mean sample spacing, and the gains are the ones ``sim`` would use
at that period (:func:`fdo_pin.control.gains.controller_values`). A bag whose header stamps are not
close to uniform (a sample more than :data:`UNIFORM_TOLERANCE` of a period from the uniform grid:
a dropped or late message) is refused, not resampled: the observer integrates over h, and samples
invented between the recorded ones would be fed to it as measurements. The log's time of sample k
is k·h from the first stamp (the stamp itself is at most 0.1 h from it).
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np
import pinocchio as pin

from ..control.controllers import Controller
from ..control.controllers.base import MIN_CONTROL_PERIOD_S, STATUS_OK
from ..errors import FdoPinError
from ..model.robot import Robot
from ..signals import Signal
from ..sim.scenarios import Scenario
from ..sim.simulate import (
    SEGMENT_S,
    MemorySink,
    Progress,
    RunInfo,
    Sink,
    _step_fault,
    ending,
    split_diagnostics,
)
from ..sim.trajectories import Recorded
from .bag import BagJointStates
from .schema import CONTROLLER_TORQUE as CONTROLLER_TORQUE_NAME

UNIFORM_TOLERANCE = 0.1  # periods: how far a header stamp may be from the uniform grid of the bag's mean spacing
RECORDED = "recorded"  # the reference that is the recording itself
CONTROLLER_TORQUE = Signal(CONTROLLER_TORQUE_NAME, "N·m", "torque the controller's step outputs (saturated) at the "
                           "recorded sample, beside the recorded effort τ", "τ_ctrl", "controller_torque")


def _seconds(stamps_ns: np.ndarray, start_ns: int) -> np.ndarray:
    return (stamps_ns - start_ns) / 1e9


def control_period(states: BagJointStates) -> float:
    """The bag's mean sample spacing h (s), once every header stamp is within :data:`UNIFORM_TOLERANCE`
    of a period of the grid ``t_0 + k·h``; else refused in one line."""
    stamps, count = states.stamps_ns, states.stamps_ns.size
    span_s = float(stamps[-1] - stamps[0]) / 1e9
    dt = float(stamps[-1] - stamps[0]) / (count - 1) / 1e9
    if not dt >= MIN_CONTROL_PERIOD_S:
        raise FdoPinError(states.source, f"header stamps span {span_s:g} s over {count} samples, a period of {dt:g} s, "
                                         f"below {MIN_CONTROL_PERIOD_S:g} s (are the stamps set?)")
    offset = _seconds(stamps, stamps[0]) / dt - np.arange(count)  # periods off the grid
    worst = int(np.argmax(np.abs(offset)))
    if abs(offset[worst]) > UNIFORM_TOLERANCE:
        raise FdoPinError(states.source, f"header stamps are not uniform: sample {worst} is {offset[worst]:+.3g} "
                                         f"period(s) off the grid of the mean spacing {dt:g} s (tolerance "
                                         f"{UNIFORM_TOLERANCE:g}): a dropped or late message; resample the bag to a "
                                         "fixed rate first")
    return dt


def reference_trajectory(states: BagJointStates, reference: BagJointStates | None) -> Recorded:
    """The reference on the joint states' time axis (s from their first stamp): the recording itself
    (``reference`` ``None``), or ``reference``'s samples, which must be in increasing time and span
    every joint state."""
    if reference is None:
        return Recorded(_seconds(states.stamps_ns, states.stamps_ns[0]), states.position, states.velocity)
    times = _seconds(reference.stamps_ns, states.stamps_ns[0])
    if np.any(np.diff(times) <= 0):
        raise FdoPinError(reference.source, "header stamps do not increase from message to message")
    end = _seconds(states.stamps_ns[-1:], states.stamps_ns[0])[0]
    if times[0] > 0 or times[-1] < end:
        raise FdoPinError(reference.source, f"spans t = {times[0]:.6g} to {times[-1]:.6g} s from the first joint state "
                                            f"of {states.topic}, which span 0 to {end:.6g} s: the reference must cover "
                                            "every sample")
    return Recorded(times, reference.position, reference.velocity)


def open_loop_scenario(states: BagJointStates, reference: Recorded, reference_source: str, dt: float) -> Scenario:
    """The bag as a scenario (what a log records of a run): the recording's first state, its duration
    (N − 1)·h, no simulated plant; the bag, its topic, the reference and its first stamp in the notes."""
    return Scenario("openloop", reference, states.position[0].copy(), states.velocity[0].copy(),
                    (states.stamps_ns.size - 1) * dt, dt, rms_start=0.0,
                    notes={"bag": str(states.path), "topic": states.topic, "reference": reference_source,
                           "bag_start_ns": int(states.stamps_ns[0]), "observer_torque": "recorded effort"})


def open_loop_step(controller: Controller) -> ca.Function:
    """The step and :attr:`~fdo_pin.control.controllers.Controller.observe` as one Function, their common
    parts (M0, C0 q̇ + G0, the observer's basis) computed once:
    ``(q, v, q_ref, v_ref, a_ref, effort, state, params) -> (tau, diagnostics, status, state_next)``."""
    n = controller.dof
    q, v, q_ref, v_ref, a_ref, effort = (ca.SX.sym(name, n) for name in ("q", "v", "q_ref", "v_ref", "a_ref", "effort"))
    state, params = ca.SX.sym("state", controller.state_size), ca.SX.sym("params", controller.layout.size)
    tau, _, diagnostics, status = controller.step(q, v, q_ref, v_ref, a_ref, state, params)
    state_next = controller.observe(q, v, q_ref, v_ref, effort, state, params)
    return ca.Function(f"{controller.step.name()}_open_loop", [q, v, q_ref, v_ref, a_ref, effort, state, params],
                       ca.cse([tau, diagnostics, status, state_next]))


def run_open_loop(robot: Robot, controller: Controller, values: Mapping[str, np.ndarray], states: BagJointStates,
                  scenario: Scenario, sinks: list[Sink] = (), progress: Progress | None = None) -> MemorySink:
    """Run ``controller`` (checked ``values`` at the period ``scenario.dt``) over ``states`` along
    ``scenario.trajectory`` (see the module docstring); every sample goes to ``sinks`` and to the
    returned record, and ``progress`` hears how far the run is after every :data:`SEGMENT_S` of it.
    Raises :class:`RunStopped` on a step fault, after every sink has been ended."""
    count, n = states.stamps_ns.size, robot.dof
    times = _seconds(states.stamps_ns, states.stamps_ns[0])
    q, v, effort = states.position, states.velocity, states.effort
    q_ref, v_ref, a_ref = scenario.trajectory.evaluate(times)
    measured_acceleration = Recorded(times, q, v).acceleration
    grid = np.arange(count) * scenario.dt
    params = controller.layout.pack(values)
    state = controller.initial_state(v[0], values)
    step = open_loop_step(controller)
    data, continuous = robot.model.createData(), robot.model.nq != robot.model.nv
    tau = np.full((count, n), np.nan)
    diagnostics = np.full((count, len(controller.diagnostics) * n), np.nan)
    td = np.full((count, n), np.nan)

    memory = MemorySink(count, n)
    sinks = [memory, *sinks]
    info = RunInfo(robot, controller.name, scenario, controller.layout.unpack(params), 0, "casadi", "recorded",
                   "none", controller.diagnostics + (CONTROLLER_TORQUE,))
    for sink in sinks:
        sink.begin(info)
    done = 0
    segment = max(1, int(round(SEGMENT_S / scenario.dt)))
    with ending(sinks):
        for end in range(segment, count + segment, segment):
            start, end = done, min(end, count)
            try:
                for k in range(start, end):
                    torque, diagnostic, code, state_next = step(q[k], v[k], q_ref[k], v_ref[k], a_ref[k], effort[k],
                                                                 state, params)
                    if int(code) != STATUS_OK:
                        raise _step_fault(times[k], int(code))
                    tau[k], diagnostics[k] = np.asarray(torque).ravel(), np.asarray(diagnostic).ravel()
                    state = np.asarray(state_next).ravel()
                    q_pin = robot.pinocchio_q(q[k]) if continuous else q[k]
                    td[k] = measured_acceleration[k] - pin.aba(robot.model, data, q_pin, v[k], effort[k])
                    done = k + 1
            finally:
                if done > start:
                    rows = slice(start, done)
                    samples = {"q": q[rows], "v": v[rows], "q_ref": q_ref[rows], "v_ref": v_ref[rows],
                               "a_ref": a_ref[rows], "tau": effort[rows], "td": td[rows],
                               **split_diagnostics(controller, diagnostics[rows]), CONTROLLER_TORQUE.name: tau[rows]}
                    for sink in sinks:
                        sink.write(grid[rows], samples)
            if progress is not None:
                progress(done, count)
    return memory


def open_loop_summary(memory: MemorySink) -> dict[str, list[float] | None]:
    """Per joint, over every sample: RMS of the recorded effort and of τ_ctrl − effort (N·m), of T_d and
    T_d − Ω (rad/s²; ``None`` without an observer)."""
    signals = memory.signals

    def rms(x: np.ndarray) -> list[float]:
        return np.sqrt(np.mean(x**2, axis=0)).tolist()

    return {"effort_rms": rms(signals["tau"]),
            "controller_minus_effort_rms": rms(signals[CONTROLLER_TORQUE.name] - signals["tau"]),
            "disturbance_rms": rms(signals["td"]),
            "disturbance_estimation_rms": rms(signals["td"] - signals["omega"]) if "omega" in signals else None}

