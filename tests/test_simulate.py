"""The closed loop: NaN handling, sinks, backends, and the integration-step choice."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import PAPER_URDF, needs_c_compiler

from fdo_pin.campaigns.paper import PAPER_GAINS, paper_gains
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.deploy.compile import compiled_controller
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.simulate import MemorySink, RunStopped, casadi_step, simulate


class RecordingSink:
    def __init__(self):
        self.count, self.status = 0, None

    def begin(self, info):
        self.info = info

    def write(self, t, samples):
        assert np.all(np.isfinite(samples["tau"]))  # a NaN torque is never applied, nor recorded
        assert all(values.shape == (t.size, 2) for values in samples.values())
        self.count += t.size

    def end(self, status):
        self.status = status


def _short(robot, duration=0.3):
    return replace(make_scenario(robot, "paper"), duration=duration)


def test_nan_torque_stops_the_run_and_is_never_applied():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "pd")
    values = controller_values(robot, controller, 1e-3)
    honest = casadi_step(controller)
    calls = []

    def failing(*args):
        tau, state, diagnostics, status = honest(*args)
        calls.append(1)
        return (np.full_like(tau, np.nan) if len(calls) == 50 else tau), state, diagnostics, status

    sink = RecordingSink()
    with pytest.raises(RunStopped, match="non-finite torque at t = 0.0490 s .*not applied"):
        simulate(robot, controller, values, _short(robot), [sink], failing)
    assert sink.count == 49 and sink.status.startswith("stopped")


def test_a_step_that_reports_a_fault_stops_the_run_and_its_torque_is_never_applied():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    sink = RecordingSink()
    faulty = casadi_step(controller)

    def step(*arguments):  # the step's own answer to a command that came out non-finite (status 2)
        tau, state, diagnostics, _ = faulty(*arguments)
        return np.zeros_like(tau), state, diagnostics, 2

    with pytest.raises(RunStopped, match="step failed at t = 0.0000 s: the torque command or the next state is "
                                         "not finite; its torque was not applied"):
        simulate(robot, controller, values, _short(robot), [sink], step_function=step)
    assert sink.count == 0 and sink.status.startswith("stopped")


def test_nan_measured_state_stops_the_run():
    robot = load_robot(PAPER_URDF)
    scenario = replace(_short(robot), q0=np.array([np.nan, 0.0]))
    sink = RecordingSink()
    with pytest.raises(RunStopped, match="measured state is not finite at t = 0.0000 s .*'joint1'"):
        run(robot, "fdo-ntsmc", scenario, sinks=[sink])
    assert sink.count == 0 and sink.status.startswith("stopped")


@needs_c_compiler
def test_compiled_backend_equals_the_casadi_backend():
    robot = load_robot(PAPER_URDF)
    scenario = _short(robot, 1.5)
    reference = run(robot, "fdo-ntsmc", scenario)
    compiled = run(robot, "fdo-ntsmc", scenario, step_function=compiled_controller(robot, "fdo-ntsmc").step,
                   backend="compiled")
    for name, values in reference.record.signals.items():
        assert np.allclose(values, compiled.record.signals[name], rtol=1e-12, atol=1e-12, equal_nan=True), name


def test_memory_sink_records_every_sample_including_the_last():
    robot = load_robot(PAPER_URDF)
    outcome = run(robot, "pd", _short(robot, 0.2))
    assert isinstance(outcome.record, MemorySink)
    assert outcome.record.t.size == 201 and np.isclose(outcome.record.t[-1], 0.2)
    assert outcome.record.status == "complete"


def _pd_first_torque(robot, scenario, plant):
    """The paper's PD (k_P = 400 N·m/rad: unsaturated here, where the designed one is at the limit)."""
    outcome = run(robot, "pd", scenario, paper_gains(), PAPER_GAINS, plant=plant)
    return outcome.record.signals["tau"][0], outcome


@pytest.mark.parametrize("plant", ["pinocchio", pytest.param("native", marks=needs_c_compiler)])
def test_the_controller_sees_the_quantized_and_noisy_measurement(plant):
    """PD's first torque is −k_P (q_meas − q_ref) − k_D q̇_meas: the encoder's rounding and the
    sensor noise must reach it (the record keeps the true q)."""
    from fdo_pin.sim.sensors import Quantization, SensorNoise

    robot = load_robot(PAPER_URDF)
    base = replace(make_scenario(robot, "paper"), duration=0.01)
    clean, outcome = _pd_first_torque(robot, base, plant)
    kp, kd = (np.asarray(outcome.summary["parameters"][key]) for key in ("kp", "kd"))
    resolution = 0.03  # coarse, so that rounding q0 = 0.1 rad to 0.09 is visible
    quantized, _ = _pd_first_torque(robot, replace(base, quantization=Quantization(resolution)), plant)
    assert np.allclose(quantized - clean, -kp * (np.round(base.q0 / resolution) * resolution - base.q0), rtol=1e-12)
    noisy, _ = _pd_first_torque(robot, replace(base, noise=SensorNoise(1e-3, 1e-2, seed=4)), plant)
    again, _ = _pd_first_torque(robot, replace(base, noise=SensorNoise(1e-3, 1e-2, seed=4)), plant)
    assert np.array_equal(noisy, again) and not np.allclose(noisy, clean)
    assert np.all(np.abs(noisy - clean) <= 6 * (kp * 1e-3 + kd * 1e-2))  # within 6 σ of the noise's effect


def test_mujoco_runs_friction_explicitly_and_the_run_size_check_counts_its_substeps():
    """MuJoCo integrates friction in its own RK4: asking it for imex is refused, and the up-front
    size check counts the explicit substeps it will take (10⁴ per 10 ms period on z1), not the imex
    count the native plant would (z1 `stress` stretched to 10⁴ s: accepted for imex, refused for MuJoCo)."""
    from fdo_pin.config import check_run_size
    from fdo_pin.errors import FdoPinError
    from fdo_pin.sim.simulate import plant_friction_scheme

    assert [plant_friction_scheme(p) for p in ("native", "pinocchio", "mujoco")] == ["auto", "auto", "explicit"]
    assert plant_friction_scheme("native", "imex") == "imex"
    with pytest.raises(FdoPinError, match="friction_scheme: the mujoco plant integrates friction explicitly"):
        plant_friction_scheme("mujoco", "imex")
    robot = load_robot("z1")
    scenario = replace(make_scenario(robot, "stress"), duration=1e4, dt=0.01)
    check_run_size(robot, scenario, "--duration", plant_friction_scheme("native"))
    with pytest.raises(FdoPinError, match=r"--duration: 1,000,001 samples × 10,\d{3} substeps = 1.\d+e\+10 plant"):
        check_run_size(robot, scenario, "--duration", plant_friction_scheme("mujoco"))
