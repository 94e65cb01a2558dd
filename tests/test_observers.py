"""Observer dynamics: initial states, the NDO's first-order estimate, and the FDO's convergence."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from conftest import PAPER_URDF

from fdo_pin.controllers import build_controller
from fdo_pin.gains import controller_values
from fdo_pin.robot import load_robot


def _setup(name):
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, name)
    values = controller_values(robot, controller, 1e-3)
    return robot, controller, values


def test_initial_states_make_the_estimates_zero():
    _, fdo, values = _setup("fdo-ntsmc")
    v0 = np.array([0.3, -0.2])
    state = fdo.initial_state(v0, values)
    assert np.allclose(state[:2], v0) and not state[2:].any()  # μ(0) = q̇(0), Ŵ(0) = 0 (D12)
    _, ndo, values = _setup("ndo-ntsmc")
    state = ndo.initial_state(v0, values)
    assert np.allclose(state + values["ndo_gain"] * v0, 0)  # T̂(0) = z + L q̇ = 0


def _track_constant_disturbance(name, steps):
    """Feed a plant q̈ = f0 + b0 u + T_d with constant T_d; return the estimate history Ω."""
    robot, controller, values = _setup(name)
    params = controller.layout.pack(values)
    dt = values["control_period"][0]
    td = np.array([0.8, -0.5])
    q, v = np.array([0.2, 0.1]), np.zeros(2)
    state = controller.initial_state(v, values)
    data = robot.model.createData()
    history = []
    for _ in range(steps):
        tau, state, diagnostics, _ = controller.step(q, v, q, v, np.zeros(2), state, params)
        tau, state = np.asarray(tau).ravel(), np.asarray(state).ravel()
        history.append(np.asarray(diagnostics).ravel()[2:4])
        acceleration = pin.aba(robot.model, data, q, v, tau) + td
        q, v = q + dt * v, v + dt * acceleration
    return np.array(history), td, dt, values


def test_ndo_estimate_follows_the_first_order_law():
    history, td, dt, values = _track_constant_disturbance("ndo-ntsmc", 200)
    gain = values["ndo_gain"][0]
    k = np.arange(1, 200)
    expected = td * (1 - (1 - gain * dt) ** k)[:, None]  # dT̂/dt = L (T_d − T̂), Euler
    assert np.allclose(history[1:], expected, rtol=1e-12, atol=1e-12)


def test_fdo_estimate_converges_to_a_constant_disturbance():
    history, td, _, _ = _track_constant_disturbance("fdo-ntsmc", 400)
    assert np.allclose(history[-1], td, atol=1e-3)
    assert np.abs(history[5] - td).max() > 0.05  # it did have to converge
