"""Controller steps against hand-written numpy evaluations of the paper's equations."""

from __future__ import annotations

import dataclasses
import re
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest
from by_hand import (
    assert_values,
    declared_friction,
    fdo_mu_next,
    fdo_weights,
    feng_by_hand,
    feng_u1,
    ndo_by_hand,
    nominal_acceleration,
    nominal_terms,
    numeric,
    priority_by_hand,
    spow,
)
from conftest import PAPER_URDF, design_by_hand, tree_urdf
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdo_pin.campaigns.paper import PAPER_GAINS, paper_gains
from fdo_pin.control.controllers import (
    REGISTRY,
    Law,
    LawTorque,
    adaptive_ntsmc,
    build_controller,
    controller_spec,
    parameter_catalog,
)
from fdo_pin.control.controllers.adaptive_ntsmc import (
    AdaptiveNTSMC,
    regularized_power,
    switching,
)
from fdo_pin.control.controllers.base import (
    SHAPE_BOUND,
    STATUS_BAD_COMMAND,
    STATUS_BAD_INPUT,
    all_finite,
    all_within,
    build_step,
)
from fdo_pin.control.controllers.computed_torque import ComputedTorque
from fdo_pin.control.controllers.feng_ntsmc import KAPPA_LIMIT, FengNTSMC
from fdo_pin.control.controllers.pd import PD
from fdo_pin.control.design import design_point
from fdo_pin.control.gains import controller_values
from fdo_pin.control.observers import NonlinearDisturbanceObserver
from fdo_pin.control.parameters import Parameter
from fdo_pin.deploy.codegen import controller_prefix, generate_controller
from fdo_pin.errors import FdoPinError
from fdo_pin.model.catalog import example_robot_data_dir
from fdo_pin.model.dynamics import TreeModel, tree_solve
from fdo_pin.model.robot import load_robot
from fdo_pin.signals import Signal
from fdo_pin.sim.scenarios import make_scenario


def hand_fdo_ntsmc(robot, p, kind, q, v, q_ref, v_ref, a_ref, mu, weights):
    """Eqs. 16–22 (torque form), eqs. 6, 7, 12 and D10, forward Euler with the newest innovation."""
    e, e_dot = q - q_ref, v - v_ref
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    friction = declared_friction(p, v_ref)
    nle = nle + friction
    gh, pq = p["exp_g"][0] / p["exp_h"][0], p["exp_p"][0] / p["exp_q"][0]
    s = e + spow(e, gh) / p["alpha"] + spow(e_dot, pq) / p["beta"]
    power = (e_dot * (e_dot**2 + p["delta"] ** 2) ** ((1 - pq) / 2)) if np.all(p["delta"] > 0) else spow(e_dot, 2 - pq)
    equivalent = p["beta"] / pq * power * (1 + gh / p["alpha"] * np.abs(e) ** (gh - 1))
    norm = min(np.abs(e).sum(), p["error_norm_limit"][0])
    switch = np.clip(s / p["phi"], -1, 1) if np.all(p["phi"] > 0) else np.sign(s)
    reaching = p["epsilon"] / (1 + p["c"] * norm) * switch + (p["k"] + p["c"] * norm) * s
    varsigma, _, weights_next, omega = fdo_weights(p, kind, q, v, q_ref, v_ref, mu, weights)
    # the model feedforward is kept whole; the law's feedback and the compensation −M0 Ω scale together
    feedforward, feedback = mass_matrix @ a_ref + nle, -mass_matrix @ (equivalent + reaching + omega)
    tau_command = feedforward + feedback
    tau = priority_by_hand(feedforward, feedback, p["effort_limit"], mass_matrix)
    mu_next = fdo_mu_next(p, mu, varsigma, nominal_acceleration(robot, q, v, tau, friction), omega)
    return tau, np.concatenate([mu_next, weights_next.reshape(-1, order="F")]), np.concatenate(
        [s, omega, np.linalg.norm(weights_next, axis=0), tau_command])


@pytest.mark.parametrize("target, scenario_name", [(str(PAPER_URDF), "paper"), ("panda", "stress")])
def test_one_fdo_ntsmc_step_equals_a_hand_written_numpy_evaluation(target, scenario_name):
    robot = load_robot(target)
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    kind = controller.observer.rule_base.kind
    rng = np.random.default_rng(5)
    # friction fed forward (neither arm declares any): D̂(q̇_ref) enters the torque and the observer's model
    values["friction_viscous"], values["friction_coulomb"] = rng.uniform(0.1, 2.0, (2, robot.dof))
    n, rules = robot.dof, controller.observer.rule_base.rules
    for _ in range(5):
        q, v = robot.sample_configuration(rng), rng.normal(size=n)
        q_ref, v_ref, a_ref = q + rng.normal(0, 0.05, n), v + rng.normal(0, 0.05, n), rng.normal(size=n)
        mu, weights = v + rng.normal(0, 0.01, n), rng.normal(0, 5, (rules, n))
        state = np.concatenate([mu, weights.reshape(-1, order="F")])
        tau, state_next, diagnostics, _ = (np.asarray(x).ravel() for x in controller.step(
            q, v, q_ref, v_ref, a_ref, state, controller.layout.pack(values)))
        expected = hand_fdo_ntsmc(robot, values, kind, q, v, q_ref, v_ref, a_ref, mu, weights)
        for ours, theirs in zip((tau, state_next, diagnostics), expected):
            assert np.allclose(ours, theirs, rtol=1e-10, atol=1e-10)


def test_paper_arm_gets_its_designed_gains_the_paper_gains_over_them_and_the_full_state_rule_base():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    assert controller.observer.rule_base.kind == "full-state" and controller.observer.rule_base.rules == 81
    designed = controller.check(controller.default_values(design_point(robot, 1e-3)), "design")
    values = controller_values(robot, controller, 1e-3)  # the sidecar holds no gains: the design's, untouched
    assert values.keys() == designed.keys() and all(np.array_equal(values[k], designed[k]) for k in values)
    assert values["phi"].min() > 0 and values["basis_on_reference"].tolist() == [1.0]
    paper = controller_values(robot, controller, 1e-3, paper_gains(), PAPER_GAINS)
    assert paper["epsilon"].tolist() == [0.3, 0.3] and paper["phi"].tolist() == [0.0, 0.0]
    assert paper["sigma"].tolist() == [250.0, 250.0] and paper["eta"].tolist() == [2e5, 2e5]


def test_default_gains_are_torque_scaled_by_the_inertia_over_the_range():
    robot = load_robot("panda")
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    inertia = design_point(robot, 1e-3).inertia_scale
    assert np.allclose(values["epsilon"] * inertia, 5.0)  # ε_i = ε_τ / M0_ii
    # ω_i = min(0.3/h, (½ τ_max / (M0_ii · 3 mrad))^½): heavy joints are bounded by their actuator
    omega = np.minimum(300.0, np.sqrt(0.5 * robot.effort_limit / (inertia * 3e-3)))
    assert np.any(omega < 300.0) and np.any(omega == 300.0)
    assert np.allclose(values["k"], 0.5 * omega**2, atol=0)
    assert np.allclose(values["phi"], 2 * values["epsilon"] / omega**2, atol=0)  # φ down to 7e-4: no 1e-8 floor
    assert controller.observer.rule_base.kind == "per-joint"


def test_the_declared_friction_is_fed_forward_by_default_on_the_paper_arm_too_and_the_paper_gains_feed_none():
    xarm7 = load_robot("xarm7")  # declares 10 … 2 N·m·s/rad and 1 N·m on every joint (Panda declares none)
    values = controller_values(xarm7, build_controller(xarm7, "fdo-ntsmc"), 1e-3)
    assert values["friction_viscous"].tolist() == [10.0, 10.0, 5.0, 5.0, 5.0, 2.0, 2.0]
    assert values["friction_coulomb"].tolist() == [1.0] * 7
    paper = load_robot(PAPER_URDF)  # its sidecar declares η_v = 2 N·m·s/rad, μ_c = 1 N·m
    values = controller_values(paper, build_controller(paper, "fdo-ntsmc"), 1e-3)
    assert values["friction_viscous"].tolist() == [2.0, 2.0] and values["friction_coulomb"].tolist() == [1.0, 1.0]
    values = controller_values(paper, build_controller(paper, "fdo-ntsmc"), 1e-3, paper_gains(), PAPER_GAINS)
    assert values["friction_viscous"].tolist() == [0.0, 0.0] and values["friction_coulomb"].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("name", ["fdo-ntsmc", "pd", "ndo-ntsmc", "computed-torque"])
def test_an_unknown_rule_base_is_refused_for_every_controller(name):
    """Not only where an FDO would read it: `--rule-base fancy` with pd must not be silently ignored."""
    with pytest.raises(FdoPinError, match="^fancy: unknown rule base; choose from full-state, per-joint$"):
        build_controller(load_robot(PAPER_URDF), name, "fancy")


def test_feng_pd_and_computed_torque_laws_by_hand():
    robot = load_robot(PAPER_URDF)
    rng = np.random.default_rng(2)
    q, v, q_ref, v_ref, a_ref = (rng.normal(size=2) for _ in range(5))
    v_ref[0] = v[0] - 2.5  # ė of the size of ė_2, so that A = C1 diag(|ė|^{β/α−1}) M0⁻¹ is far from rank one
    e, e_dot = q - q_ref, v - v_ref
    mass_matrix, nle, gravity = nominal_terms(robot, q, v)
    scenario = make_scenario(robot, "paper")

    def step(name, overrides=None):  # the paper's gains: PD without gravity compensation, no friction fed forward
        controller = build_controller(robot, name)
        values = controller_values(robot, controller, scenario.dt, {**paper_gains(), **(overrides or {})}, "test")
        state = np.zeros(controller.state_size)
        tau, _, diagnostics, _ = controller.step(q, v, q_ref, v_ref, a_ref, state, controller.layout.pack(values))
        return np.asarray(tau).ravel(), np.asarray(diagnostics).ravel(), values

    limit = np.full(2, 100.0)
    tau, _, p = step("pd")
    assert np.allclose(tau, priority_by_hand(np.zeros(2), -p["kp"] * e - p["kd"] * e_dot, limit, mass_matrix))
    tau, _, p = step("computed-torque", {"natural_frequency": [9.0, 13.0], "damping_ratio": [0.7, 1.3]})
    omega, zeta = np.array([9.0, 13.0]), np.array([0.7, 1.3])
    feedback = -mass_matrix @ (2 * zeta * omega * e_dot + omega**2 * e)
    assert np.allclose(tau, priority_by_hand(mass_matrix @ a_ref + nle, feedback, limit, mass_matrix), rtol=1e-12,
                       atol=0)
    _, diagnostics, p = step("ndo-ntsmc")
    s, u1, u2 = feng_by_hand(p, mass_matrix, e, e_dot, 2)  # the spectral norm for n = 2 (D18)
    estimate = np.zeros(2) + p["ndo_gain"] * v  # T̂ = z + L q̇ with the state z = 0 (D21)
    expected = nle + mass_matrix @ a_ref + u1 + u2 - mass_matrix @ estimate  # D20
    assert np.allclose(diagnostics[:2], s, rtol=1e-12, atol=0)
    assert np.allclose(diagnostics[2:4], estimate, rtol=1e-12, atol=0)
    assert np.allclose(diagnostics[4:6], expected, rtol=1e-12, atol=0)  # unsaturated command


def test_the_weight_projection_puts_every_column_back_on_its_bound():
    """D10: a column of Ŵ beyond m_w is rescaled onto ‖ŵ_i‖ = m_w, one inside is left alone."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3, paper_gains(), PAPER_GAINS)  # the paper's m_w = 100 rad/s²
    rules = controller.observer.rule_base.rules
    weights = np.zeros((rules, 2))
    weights[:, 0] = 50.0  # ‖ŵ_1‖ = 450 > m_w = 100
    weights[:, 1] = 1.0  # ‖ŵ_2‖ = 9 < 100
    state = np.concatenate([np.zeros(2), weights.reshape(-1, order="F")])
    q = np.array([0.1, 0.2])
    _, state_next, diagnostics, _ = controller.step(q, np.zeros(2), q, np.zeros(2), np.zeros(2), state,
                                                    controller.layout.pack(values))
    norms = np.linalg.norm(np.asarray(state_next).ravel()[2:].reshape(rules, 2, order="F"), axis=0)
    assert norms[0] == pytest.approx(100.0, rel=1e-12) and norms[1] == pytest.approx(9.0, rel=1e-3)
    assert np.allclose(np.asarray(diagnostics).ravel()[4:6], norms)  # the published weight norms


def test_ndo_ntsmc_above_two_joints_uses_the_frobenius_norm_by_hand():
    robot = load_robot("ur5")
    controller = build_controller(robot, "ndo-ntsmc")
    p = controller_values(robot, controller, 1e-3)
    rng = np.random.default_rng(4)
    q, v = robot.sample_configuration(rng), rng.normal(size=6)
    q_ref, v_ref, a_ref = q + rng.normal(0, 0.05, 6), v + rng.normal(0, 0.5, 6), rng.normal(size=6)
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    _, u1, u2 = feng_by_hand(p, mass_matrix, q - q_ref, v - v_ref, "fro")
    state = np.zeros(6)  # z = 0: T̂ = L q̇
    _, _, diagnostics, _ = controller.step(q, v, q_ref, v_ref, a_ref, state, controller.layout.pack(p))
    expected = nle + mass_matrix @ a_ref + u1 + u2 - mass_matrix @ (p["ndo_gain"] * v)
    assert np.allclose(np.asarray(diagnostics).ravel()[12:18], expected, rtol=1e-10, atol=0)


def test_pd_gravity_compensation_adds_plus_g0():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "pd")
    values = controller_values(robot, controller, 1e-3, {"gravity_compensation": 1}, "test")
    q, v = np.array([0.3, -0.4]), np.array([0.1, 0.2])
    _, _, gravity = nominal_terms(robot, q, v)
    _, _, diagnostics, _ = controller.step(q, v, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(0),
                                           controller.layout.pack(values))
    expected = gravity - values["kp"] * q - values["kd"] * v
    assert np.allclose(np.asarray(diagnostics).ravel(), expected, rtol=1e-12, atol=0)


def test_torque_is_saturated_at_the_effort_limit_and_the_command_is_reported():
    robot = load_robot("ur5")
    controller = build_controller(robot, "pd")
    values = controller_values(robot, controller, 1e-3)
    values["kp"] = np.full(6, 1e4)
    q = np.zeros(6)
    tau, _, diagnostics, _ = controller.step(q, q, q + 1.0, q, q, np.zeros(0), controller.layout.pack(values))
    # 10⁴ N·m asked of every joint: scaled as a whole to the tightest limit (28 N·m), direction kept
    assert np.allclose(np.asarray(tau).ravel(), 28.0)
    assert [signal.name for signal in controller.diagnostics] == ["tau_command"]
    assert np.allclose(np.asarray(diagnostics).ravel(), 1e4)


def _saturation_function(n: int, solve=None) -> ca.Function:
    """``priority_saturation`` of n joints as a CasADi Function (ff, fb, limit, M) -> τ."""
    from fdo_pin.control.controllers.base import priority_saturation

    ff, fb, limit, mass = (ca.SX.sym("ff", n), ca.SX.sym("fb", n), ca.SX.sym("limit", n), ca.SX.sym("M", n, n))
    extra = () if solve is None else (solve,)
    return ca.Function("sat", [ff, fb, limit, mass], [priority_saturation(ff, fb, limit, mass, *extra)])


def _random_saturation_cases(n: int, count: int, seed: int):
    """``count`` random coupled arms: (feedforward within 90 % of the limits, a feedback from 0.1 to 20
    times the limits, the limits, an SPD mass matrix)."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        root = rng.normal(size=(n, n))
        mass_matrix = root @ root.T + 0.1 * np.eye(n)
        lim = rng.uniform(1.0, 100.0, n)
        feedforward = rng.uniform(-0.9, 0.9, n) * lim
        feedback = rng.normal(0.0, 1.0, n) * lim * rng.choice([0.1, 1.0, 20.0], n)
        yield feedforward, feedback, lim, mass_matrix


def test_priority_saturation_by_hand():
    function = _saturation_function(2)
    coupled, diagonal = np.array([[2.0, 1.0], [1.0, 2.0]]), np.eye(2)
    cases = [
        (diagonal, [1.0, -2.0], [4.0, 3.0], [10.0, 10.0], [5.0, 1.0]),  # within limits: unchanged
        (diagonal, [5.0, 0.0], [10.0, -2.0], [10.0, 10.0], [10.0, -2.0]),  # λ* = 0.5 on joint 1, joint 2 whole
        (coupled, [0.0, 0.0], [40.0, -30.0], [10.0, 10.0], [10.0, -7.5]),  # both over: directional, λ* = 0.25
        # joint 1 over (λ* = 1/3): with τ_1 = 10, joint 2 keeps a*_2 = −8 (M a = τ: a = (9, −8)) at τ_2 = 5 − 12λ
        (coupled, [0.0, 0.0], [30.0, 3.0], [10.0, 10.0], [10.0, -7.0]),  # λ = 1
        (coupled, [0.0, 0.0], [30.0, 3.0], [10.0, 5.0], [10.0, -5.0]),  # joint 2's limit: λ = 5/6
        (diagonal, [12.0, 0.0], [1.0, 20.0], [10.0, 10.0], [10.0, 10.0]),  # joint 1's ff alone over: clipped
    ]
    for mass_matrix, feedforward, feedback, limits, expected in cases:
        assert np.allclose(np.asarray(function(feedforward, feedback, limits, mass_matrix)).ravel(), expected)


def test_priority_saturation_keeps_the_limits_the_directional_share_and_the_free_joints_acceleration():
    """Against numpy on random arms: |τ| ≤ L; the joints S the correction drives past their limits
    get ``τ_ff + λ* τ_fb`` (λ* the one scale for the whole correction); the others' acceleration
    ``M⁻¹(τ − τ_ff)`` is ``λ a*`` with one λ ∈ [λ*, 1], ``a* = M⁻¹ τ_fb``, the largest: 1 or a
    joint of U at its limit."""
    function = _saturation_function(5)
    partial = 0
    for feedforward, feedback, lim, mass_matrix in _random_saturation_cases(5, 300, seed=3):
        tau = np.asarray(function(feedforward, feedback, lim, mass_matrix)).ravel()
        assert np.all(np.abs(tau) <= lim * (1 + 1e-12))
        over = np.abs(feedforward + feedback) > lim
        allowed = np.where(feedback != 0, (lim - np.sign(feedback) * feedforward) / np.abs(feedback), np.inf)
        directional = min(1.0, allowed.min())
        assert np.allclose(tau[over], (feedforward + directional * feedback)[over])
        if not np.any(over):
            assert np.allclose(tau, feedforward + feedback)
            continue
        if np.all(over):
            continue
        asked = np.linalg.solve(mass_matrix, feedback)[~over]
        got = np.linalg.solve(mass_matrix, tau - feedforward)[~over]
        scale = got @ asked / (asked @ asked)
        assert np.allclose(got, scale * asked, rtol=1e-7, atol=1e-9 * np.abs(asked).max())
        assert directional - 1e-9 <= scale <= 1 + 1e-9
        assert scale >= 1 - 1e-9 or np.any(np.abs(tau[~over]) >= lim[~over] * (1 - 1e-9))  # the largest λ
        partial += 1
    assert partial > 50  # the case the test is about was drawn often


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"exp_p": 4}, "positive odd integer"),
        ({"exp_p": 7, "exp_q": 3}, "1 < p/q < 2"),
        ({"exp_p": 3, "exp_q": 3}, r"1 < p/q < 2 \(eq. 16\), got p/q = 1$"),
        ({"exp_g": 5, "exp_h": 3}, "g/h > p/q"),
        ({"epsilon": -1.0}, r"'epsilon' is outside its range 0 ≤ epsilon ≤ 1e\+10 rad/s²: got -1$"),
        ({"sigma": 0.0}, r"'sigma' is outside its range 0 < sigma ≤ 2e\+06 1/s: got 0$"),
        ({"k": 1e308}, r"'k' is outside its range 0 ≤ k ≤ 4e\+12 1/s²: got 1e\+308$"),
        ({"k": 99999999999999999999}, r"'k' is outside its range 0 ≤ k ≤ 4e\+12 1/s²: got 1e\+20$"),
        ({"k": [[1.0, 2.0]]}, r"'k' must be a number or a flat list of numbers, got \[\[1.0, 2.0\]\]$"),
        ({"k": "5"}, "'k' must be a number or a flat list of numbers, got '5'"),
        ({"k": True}, "'k' must be a number or a flat list of numbers, got True"),
        ({"k": float("nan")}, "NaN"),
        ({"alpha": [1.0, 2.0, 3.0]}, "needs 2 value"),
        ({"nonsense": 1.0}, "unknown parameter"),
        ({"sigma": 2500.0}, "unstable at the control period"),
    ],
)
def test_invalid_gains_are_refused(overrides, message):
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    with pytest.raises(FdoPinError, match=message) as refused:
        controller_values(robot, controller, 1e-3, overrides, "test.toml")
    assert refused.value.source == "test.toml"  # every refusal names its input


@pytest.mark.parametrize("alpha, beta", [(3, 3), (3, 7), (5, 3)])
def test_feng_exponents_outside_one_to_two_are_refused_naming_the_input(alpha, beta):
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "ndo-ntsmc")
    with pytest.raises(FdoPinError) as refused:
        controller_values(robot, controller, 1e-3, {"exp_alpha": alpha, "exp_beta": beta}, "test.toml")
    assert str(refused.value) == f"test.toml: exponents need 1 < exp_beta/exp_alpha < 2 (D17), got {beta / alpha:g}"


def test_an_adaptation_gain_stable_only_near_the_sets_is_accepted_with_a_note():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    with pytest.warns(UserWarning, match=r"stable only while ‖ξ‖² < 0.62"):
        controller_values(robot, controller, 4e-3, paper_gains(), PAPER_GAINS)  # the paper's η = 2e5 at 4 ms: 4 − 2·1 over 3.2
    with pytest.warns(UserWarning, match=r"stable only while ‖ξ‖² < 0.88"):
        controller_values(robot, controller, 1e-3, {**paper_gains(), "eta": 4e6}, "test.toml")  # (4 − 0.5)/4


@pytest.mark.parametrize("name", ["fdo-ntsmc", "ndo-ntsmc", "pd"])
def test_observe_advances_the_observer_with_an_applied_torque_as_the_step_does_with_its_own(name):
    """``observe(…, τ, …)``: the FDO's eqs. 7, 12 (the NDO's D21) by hand with f0 + b0 τ for a torque the
    step did not choose (a recorded effort); with the step's own τ, the step's state_next exactly."""
    robot = load_robot("paper_3joint")
    controller = build_controller(robot, name)
    values = controller_values(robot, controller, 1e-3)
    values["friction_viscous"] = np.array([0.3, 0.2, 0.1])  # D̂(q̇_ref) enters the observer's model
    params = controller.layout.pack(values)
    rng = np.random.default_rng(3)
    n = robot.dof
    q, v = robot.sample_configuration(rng), rng.normal(size=n)
    q_ref, v_ref, a_ref = q + rng.normal(0, 0.05, n), v + rng.normal(0, 0.05, n), rng.normal(size=n)
    state = rng.normal(0, 2, controller.state_size)
    applied = rng.normal(0, 5, n)
    observed = np.asarray(controller.observe(q, v, q_ref, v_ref, applied, state, params)).ravel()
    acceleration = nominal_acceleration(robot, q, v, applied, declared_friction(values, v_ref))
    if name == "fdo-ntsmc":
        rules = controller.observer.rule_base.rules
        mu, weights = state[:n], state[n:].reshape(rules, n, order="F")
        varsigma, _, weights_next, omega = fdo_weights(values, controller.observer.rule_base.kind, q, v, q_ref, v_ref,
                                                       mu, weights)
        expected = np.concatenate([fdo_mu_next(values, mu, varsigma, acceleration, omega),
                                   weights_next.reshape(-1, order="F")])
    elif name == "ndo-ntsmc":
        expected = ndo_by_hand(values, state, v, acceleration)[1]
    else:
        expected = np.zeros(0)
    assert np.allclose(observed, expected, rtol=1e-10, atol=1e-10)
    tau, state_next, _, _ = controller.step(q, v, q_ref, v_ref, a_ref, state, params)
    own = np.asarray(controller.observe(q, v, q_ref, v_ref, np.asarray(tau).ravel(), state, params)).ravel()
    assert np.array_equal(own, np.asarray(state_next).ravel())
    for bad in (np.nan, np.inf, 2e8):  # an input or a torque the step would refuse leaves the state as it was
        for position in range(5):  # q, q̇, q_ref, q̇_ref, τ
            broken = [x.copy() for x in (q, v, q_ref, v_ref, applied)]
            broken[position][1] = bad
            assert np.array_equal(np.asarray(controller.observe(*broken, state, params)).ravel(), state)


def test_every_registered_controller_builds_a_step_with_the_contract():
    robot = load_robot("ur5")
    for name in REGISTRY:
        controller = build_controller(robot, name)
        assert controller.step.name_in() == ["q", "v", "q_ref", "v_ref", "a_ref", "state", "params"]
        assert controller.step.name_out() == ["tau", "state_next", "diagnostics", "status"]
        assert controller.step.size1_out(2) == len(controller.diagnostics) * robot.dof
    published = {name: [signal.name for signal in build_controller(robot, name).diagnostics] for name in REGISTRY}
    assert published["fdo-ntsmc"] == ["s", "omega", "weight_norm", "tau_command"]
    assert published["ndo-ntsmc"] == ["s", "omega", "tau_command"]
    assert published["pd"] == published["computed-torque"] == ["tau_command"]


def test_a_parameter_name_means_one_thing_with_one_unit_everywhere():
    seen = {}
    for name in REGISTRY:
        for parameter in build_controller(load_robot(PAPER_URDF), name).layout.parameters:
            meaning = (parameter.unit, parameter.constraint, parameter.per_joint, parameter.size)
            assert seen.setdefault(parameter.name, meaning) == meaning, (name, parameter.name)


@pytest.mark.parametrize("name", list(REGISTRY))
def test_a_non_finite_input_gives_the_fault_status_and_the_safe_zero_torque(name):
    robot = load_robot("ur5")
    controller = build_controller(robot, name)
    values = controller_values(robot, controller, 1e-3)
    params = controller.layout.pack(values)
    rng = np.random.default_rng(11)
    n = robot.dof
    inputs = [robot.sample_configuration(rng), rng.normal(size=n), *(rng.normal(size=n) for _ in range(3)),
              np.asarray(controller.initial_state(np.zeros(n), values), dtype=float)]
    tau, state_next, _, status = controller.step(*inputs, params)
    assert int(status) == 0 and np.all(np.isfinite(np.asarray(tau)))
    for slot in range(len(inputs)):
        if inputs[slot].size == 0:
            continue
        for bad in (np.nan, np.inf, -np.inf):
            broken = [x.copy() for x in inputs]
            broken[slot][rng.integers(broken[slot].size)] = bad
            tau, state_next, _, status = controller.step(*broken, params)
            assert int(status) == 1, (slot, bad)
            assert np.all(np.asarray(tau) == 0.0)
            assert np.array_equal(np.asarray(state_next).ravel(), broken[5], equal_nan=True)
    nan_gain = params.copy()
    nan_gain[-1] = np.nan
    assert int(controller.step(*inputs, nan_gain)[3]) == 1


# ---- Property: every controller's step gives a finite torque within the limits for every finite
# input inside the documented domain (|q|, |q̇|, references ≤ 1e8), however far from the reference
# or the fuzzy sets, and for any finite observer state.



PROPERTY_ROBOTS = ["paper_2dof", "ur5", "panda", "so100", "finger_edu", "double_pendulum_continuous", "allegro",
                   "tree"]


@lru_cache(maxsize=None)
def _robot(target):
    if target == "allegro":  # a 16-joint tree with heavy friction on 10–60 g links
        return load_robot(example_robot_data_dir() / "allegro_hand_description/urdf/allegro_right_hand.urdf")
    if target == "tree":  # a random-shaped URDF: branches, prismatic, continuous and fixed joints
        import tempfile
        from pathlib import Path

        path = Path(tempfile.mkdtemp()) / "tree.urdf"
        path.write_text(tree_urdf())
        return load_robot(path)
    return load_robot(target)


@lru_cache(maxsize=None)
def _built(target, name, with_paper_gains=False):
    robot = _robot(target)
    controller = build_controller(robot, name)
    overrides = paper_gains() if with_paper_gains else None
    return robot, controller, controller.layout.pack(controller_values(robot, controller, 1e-3, overrides, PAPER_GAINS))


finite = st.floats(min_value=-1e8, max_value=1e8, allow_nan=False, allow_infinity=False)


@pytest.mark.parametrize("target", PROPERTY_ROBOTS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(data=st.data())
def test_every_step_gives_a_finite_limited_torque_for_any_finite_input(target, data):
    name = data.draw(st.sampled_from(list(REGISTRY)))
    robot, controller, params = _built(target, name)
    n = robot.dof
    vectors = [np.array(data.draw(st.lists(finite, min_size=n, max_size=n))) for _ in range(5)]
    state = np.array(data.draw(st.lists(finite, min_size=controller.state_size, max_size=controller.state_size)))
    tau, state_next, diagnostics, status = (np.asarray(x).ravel() for x in controller.step(*vectors, state, params))
    assert int(status[0]) == 0
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= robot.effort_limit * (1 + 1e-12))
    assert np.all(np.isfinite(state_next)) and np.all(np.isfinite(diagnostics[~np.isnan(diagnostics)]))


@pytest.mark.parametrize("name", ["fdo-ntsmc", "ntsmc", "ndo-adaptive-ntsmc"])
def test_the_exact_power_is_finite_and_sensible_at_and_near_zero_velocity(name):
    """With the paper's φ = δ = 0, ė = 1e-200 must not give −inf (0^(−1/3) after x² underflowed)."""
    robot, controller, params = _built("paper_2dof", name, with_paper_gains=True)
    state = np.asarray(controller.initial_state(np.zeros(2), controller.layout.unpack(params))).ravel()
    q, refs = np.array([0.1, -0.2]), [np.zeros(2), np.zeros(2), np.zeros(2)]
    torques = []
    for speed in (0.0, 1e-300, 1e-200, 1e-100, 1e-12):
        tau, _, _, status = controller.step(q, np.full(2, speed), *refs, state, params)
        assert int(status) == 0
        torques.append(np.asarray(tau).ravel())
    assert np.all(np.isfinite(torques))
    # ė^(1/3) from 1e-300 to 1e-12 is below 1e-4 rad/s: the torque moves by less than 1 % of the limit
    assert np.max(np.abs(np.array(torques) - torques[0])) < 1.0


# ---- What each controller declares: every parameter's name, unit, constraint and size (on a 2-joint arm), its
# state blocks and its diagnostics, in order, as docs/method.md and the module docstrings give them. The layout, the
# validation, the parameter catalog and the generated C header must all say the same.

COMMON = [("control_period", "s", "positive", 1), ("effort_limit", "N·m", "limit", 2),
          ("friction_viscous", "N·m·s/rad", "nonnegative", 2), ("friction_coulomb", "N·m", "nonnegative", 2)]
ADAPTIVE_NTSMC = [
    ("alpha", "rad^(g/h-1)", "positive", 2), ("beta", "(rad/s)^(p/q)/rad", "positive", 2),
    ("exp_g", "-", "odd", 1), ("exp_h", "-", "odd", 1), ("exp_p", "-", "odd", 1), ("exp_q", "-", "odd", 1),
    ("epsilon", "rad/s²", "nonnegative", 2), ("k", "1/s²", "nonnegative", 2), ("c", "1/(s²·rad)", "nonnegative", 1),
    ("error_norm_limit", "rad", "positive", 1), ("phi", "rad", "nonnegative", 2), ("delta", "rad/s", "nonnegative", 2),
]
FENG_NTSMC = [("c1", "rad^(1-β/α)·s^(β/α)", "positive", 2), ("exp_alpha", "-", "odd", 1), ("exp_beta", "-", "odd", 1),
              ("gamma", "N·m", "nonnegative", 1)]
PD_LAW = [("kp", "N·m/rad", "nonnegative", 2), ("kd", "N·m·s/rad", "nonnegative", 2),
          ("gravity_compensation", "-", "flag", 1)]
COMPUTED_TORQUE = [("natural_frequency", "rad/s", "nonnegative", 2), ("damping_ratio", "-", "nonnegative", 2)]
# the FDO over the paper arm's full-state rule base: 4 inputs × 3 sets, 81 rules
FDO = ([("sigma", "1/s", "positive", 2), ("eta", "1/s²", "positive", 2), ("weight_bound", "rad/s²", "positive", 2),
        ("basis_on_reference", "-", "flag", 1), ("normalized_adaptation", "-", "flag", 1),
        ("fuzzy_centres", "rad | rad/s", "any", 12),
        ("fuzzy_widths", "rad | rad/s", "positive", 4)],
       [("mu", "2", "rad/s"), ("weights", "81x2", "rad/s²")], [("omega", "rad/s²"), ("weight_norm", "rad/s²")])
NDO = ([("ndo_gain", "1/s", "positive", 2)], [("z", "2", "rad/s²")], [("omega", "rad/s²")])
NO_OBSERVER = ([], [], [])
SURFACE = [("s", "rad")]
DECLARED = {  # controller: (law parameters, law diagnostics, observer)
    "fdo-ntsmc": (ADAPTIVE_NTSMC, SURFACE, FDO), "ntsmc": (ADAPTIVE_NTSMC, SURFACE, NO_OBSERVER),
    "fdo-pd": (PD_LAW, [], FDO), "ndo-ntsmc": (FENG_NTSMC, SURFACE, NDO),
    "ndo-adaptive-ntsmc": (ADAPTIVE_NTSMC, SURFACE, NDO), "pd": (PD_LAW, [], NO_OBSERVER),
    "computed-torque": (COMPUTED_TORQUE, [], NO_OBSERVER),
}
VIOLATION = {"positive": (0.0, "is outside its range"), "limit": (0.0, "is outside its range"),
             "nonnegative": (-1.0, "is outside its range"), "odd": (2.0, "must be a positive odd integer"),
             "flag": (0.5, "must be 0 or 1")}


def _header_rows(header, prefix, block):
    """``(NAME, offset, size, unit, doc)`` of every ``#define <P>_<block>_<NAME> offset  /* [size] unit: doc */``."""
    return re.findall(rf"#define {prefix.upper()}_{block}_(\w+) (\d+)  /\* \[([\dx]+)\] (.*?): (.*) \*/", header)


def test_the_table_names_every_registered_controller():
    assert sorted(DECLARED) == sorted(REGISTRY)


@pytest.mark.parametrize("name", list(DECLARED))
def test_parameters_state_and_diagnostics_are_declared_with_their_units_in_the_layout_the_checks_and_the_header(
        name, tmp_path):
    law_parameters, law_diagnostics, (observer_parameters, state_blocks, observer_diagnostics) = DECLARED[name]
    parameters = COMMON + law_parameters + observer_parameters
    robot = load_robot(PAPER_URDF)
    prefix = controller_prefix(robot, name)
    controller = build_controller(robot, name, function_name=prefix)
    assert [(p.name, p.unit, p.constraint, p.length(2)) for p in controller.layout.parameters] == parameters
    catalog = parameter_catalog(2)
    for parameter, unit, constraint, size in law_parameters + observer_parameters:
        assert (catalog[parameter].unit, catalog[parameter].constraint, catalog[parameter].length(2)) == (
            unit, constraint, size)

    values = controller_values(robot, controller, 1e-3)
    generate_controller(robot, controller, controller.layout.pack(values), tmp_path)
    header = (tmp_path / f"{prefix}_step.h").read_text()
    offsets = np.cumsum([0] + [size for *_, size in parameters])
    in_header = {block: _header_rows(header, prefix, block) for block in ("PARAM", "STATE", "DIAGNOSTICS")}
    assert [(key.lower(), int(offset), int(size), unit) for key, offset, size, unit, _ in in_header["PARAM"]] == [
        (parameter, offset, size, unit) for (parameter, unit, _, size), offset in zip(parameters, offsets)]
    state_offsets = np.cumsum([0] + [int(np.prod([int(d) for d in shape.split("x")])) for _, shape, _ in state_blocks])
    assert [(key.lower(), int(offset), shape, unit) for key, offset, shape, unit, _ in in_header["STATE"]] == [
        (block, offset, shape, unit) for (block, shape, unit), offset in zip(state_blocks, state_offsets)]
    diagnostics = law_diagnostics + observer_diagnostics + [("tau_command", "N·m")]
    assert [(key.lower(), int(offset), size, unit) for key, offset, size, unit, _ in in_header["DIAGNOSTICS"]] == [
        (signal, 2 * index, "2", unit) for index, (signal, unit) in enumerate(diagnostics)]
    assert all(doc.strip() and doc != "None" for rows in in_header.values() for *_, doc in rows)  # each says what it is
    assert [doc.rsplit("; ", 1)[1] for *_, doc in in_header["PARAM"]] == [
        p.range_text() for p in controller.layout.parameters]  # ... and the range fdo-pin accepts

    for parameter, _, constraint, size in parameters:
        if constraint == "any":
            controller.check({**values, parameter: np.full(size, -5.0)}, "gains.toml")
            continue
        bad, message = VIOLATION[constraint]
        with pytest.raises(FdoPinError, match=f"parameter '{parameter}' {message}") as refused:
            controller.check({**values, parameter: np.full(size, bad)}, "gains.toml")
        assert refused.value.source == "gains.toml"
    for parameter in controller.layout.parameters:  # every range is finite and refused beyond its ends
        low, high = parameter.bounds
        size = parameter.length(2)
        beyond = [np.nextafter(high, np.inf), 1e308] + ([] if parameter.constraint == "limit" else [np.inf])
        for bad in beyond + ([np.nextafter(low, -np.inf)] if low > 0 or parameter.constraint == "any" else []):
            with pytest.raises(FdoPinError, match=f"parameter '{parameter.name}' is outside its range "
                                                  f"{re.escape(parameter.range_text())}: got "):
                controller.check({**values, parameter.name: np.full(size, bad)}, "gains.toml")


def test_a_built_controller_carries_its_name_its_c_symbols_and_its_options():
    """The step is named after the controller (``-`` → ``_``) unless ``function_name`` says otherwise, and the initial
    state Function is ``<step>_initial_state(v0, params) -> (state, status)``: the symbols the generated C API calls."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    assert controller.name == "fdo-ntsmc" and controller.step.name() == "fdo_ntsmc"
    assert controller.initial.name() == "fdo_ntsmc_initial_state"
    assert controller.initial.name_in() == ["v0", "params"] and controller.initial.name_out() == ["state", "status"]
    assert controller.observe.name() == "fdo_ntsmc_observe" and controller.observe.name_out() == ["state_next"]
    assert controller.observe.name_in() == ["q", "v", "q_ref", "v_ref", "tau", "state", "params"]
    custom = build_controller(robot, "fdo-ntsmc", rule_base="per-joint", function_name="arm_step")
    assert custom.step.name() == "arm_step" and custom.initial.name() == "arm_step_initial_state"
    assert custom.observer.rule_base.kind == "per-joint" and custom.state_size == 2 + 9 * 2  # μ, then 3² rules × 2


def test_a_step_argument_of_the_wrong_size_and_a_bad_c_name_are_refused_naming_the_input():
    """Non-finite values are the step's own business (status 1, tested below); a wrong size is a refusal."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "pd")
    zeros, params = np.zeros(2), controller.layout.pack(controller_values(robot, controller, 1e-3))
    with pytest.raises(FdoPinError, match="needs 2 value") as refused:
        controller.step(np.zeros(3), zeros, zeros, zeros, zeros, np.zeros(0), params)
    assert refused.value.source == "pd(q)"
    with pytest.raises(FdoPinError, match="not a valid function name") as refused:
        build_controller(robot, "pd", function_name="2pd")
    assert refused.value.source == "function_name '2pd'"


def test_an_unknown_controller_is_refused_naming_it_and_every_choice():
    with pytest.raises(FdoPinError) as refused:
        controller_spec("fdo-magic")
    assert refused.value.source == "fdo-magic"
    assert refused.value.problem == "unknown controller; choose from " + ", ".join(REGISTRY)  # the seven of DECLARED


class SpringLaw(Law):
    """A law written in this test: ``τ = k (q_ref − q) + (v_ref − v)/2`` on the raw measured and reference inputs."""

    name = "spring"
    diagnostics = (Signal("stretch", "rad", "q_ref − q", "q_ref − q", "stretch"),)

    def parameters(self, dof):
        return (Parameter("stiffness", "N·m/rad", "spring constant k", per_joint=True, bounds=(0.0, 1e6)),)

    def default_values(self, design):
        return {"stiffness": np.full(design.dof, 3.0)}

    def torque(self, inputs):
        stretch = inputs.q_ref - inputs.q
        feedback = inputs.p["stiffness"] * stretch + (inputs.v_ref - inputs.v) / 2
        return LawTorque(feedforward=0 * inputs.q, feedback=feedback, signals={"stretch": stretch})


def test_a_law_defined_in_a_test_composes_with_the_ndo_by_the_shared_mechanism():
    """build_step alone turns a new law plus an observer into a step: τ = τ_law − M0 T̂ within the limits, the
    observer advanced with the applied τ through the nominal model with its declared friction at q̇_ref, the law's
    own diagnostic published before the observer's (D20, D21)."""
    robot = load_robot(PAPER_URDF)
    controller = build_step("spring-ndo", TreeModel.from_robot(robot), SpringLaw(), NonlinearDisturbanceObserver())
    assert [signal.name for signal in controller.diagnostics] == ["stretch", "omega", "tau_command"]
    values = controller.check({**controller.default_values(design_by_hand()), "ndo_gain": [30.0, 50.0]}, "test")
    q, v, q_ref, v_ref, z = np.array([0.3, -0.2]), np.array([0.5, 0.1]), np.array([0.1, 0.4]), np.array([-0.2, 0.3]), \
        np.array([-14.5, -3.0])  # T̂ = z + L q̇ = (0.5, 2) rad/s²
    tau, z_next, diagnostics, status = (np.asarray(x).ravel() for x in controller.step(
        q, v, q_ref, v_ref, np.zeros(2), z, controller.layout.pack(values)))
    mass_matrix, _, _ = nominal_terms(robot, q, v)
    estimate = z + values["ndo_gain"] * v
    expected = 3.0 * (q_ref - q) + (v_ref - v) / 2 - mass_matrix @ estimate
    assert status[0] == 0 and np.all(np.abs(expected) < 40.0)  # within the 40 N·m limit of joint 1: unsaturated
    assert np.allclose(tau, expected, rtol=1e-12, atol=0)
    acceleration = nominal_acceleration(robot, q, v, tau, declared_friction(values, v_ref))  # D̂ ≠ 0 by design
    _, expected_z = ndo_by_hand(values, z, v, acceleration)
    assert np.allclose(z_next, expected_z, rtol=1e-12, atol=0)
    assert np.allclose(diagnostics, np.concatenate([q_ref - q, estimate, expected]), rtol=1e-12, atol=0)


# ω_c,i = min(0.3/h, (½ τ_max,i / (M0_ii · 3 mrad))^½) at the design point by hand: joint 1's 40 N·m bounds it
BANDWIDTH_BY_HAND = np.array([np.sqrt(0.5 * 40.0 / (2.0 * 3e-3)), 0.3 / 2e-3])


def test_default_law_gains_follow_the_design_point_by_hand():
    design = design_by_hand()  # h = 2 ms, M0_ii ≈ (2, 0.25) kg·m², effort limits (40 N·m, none)
    omega = BANDWIDTH_BY_HAND  # K = ω_c², D = 2ζω_c with ζ = 1; k = K/2, ε/φ = K/2
    assert omega[0] < 0.3 / 2e-3
    assert_values(AdaptiveNTSMC().default_values(design), {
        "alpha": [3.0, 3.0], "beta": 2 * omega * 5 / 3,  # slope β (q/p) δ^{1−p/q} = D at δ = 1 rad/s
        "exp_g": [7.0], "exp_h": [3.0], "exp_p": [5.0], "exp_q": [3.0], "epsilon": [2.5, 20.0],  # 5 N·m / M0_ii
        "k": omega**2 / 2, "c": [5.0], "error_norm_limit": [1.0], "phi": np.array([5.0, 40.0]) / omega**2,
        "delta": [1.0, 1.0]})
    feng = {"c1": [0.9, 0.9], "exp_alpha": [3.0], "exp_beta": [5.0], "gamma": [2.0]}  # Γ: 5 % of the tightest limit
    assert_values(FengNTSMC().default_values(design), feng)
    unlimited = dataclasses.replace(design, effort_limit=np.full(2, np.inf))
    assert_values(FengNTSMC().default_values(unlimited), {**feng, "gamma": [5.0]})  # no limit anywhere: Γ = 5 N·m
    assert_values(PD().default_values(design),  # the same ω_c, critically damped, on M0_ii
                  {"kp": omega**2 * [2.0, 0.25], "kd": 2 * omega * [2.0, 0.25], "gravity_compensation": [0.0]})
    assert_values(ComputedTorque().default_values(design), {"natural_frequency": omega, "damping_ratio": [1.0, 1.0]})


def test_the_adaptive_defaults_set_the_linear_slope_for_any_damping_and_regularization(monkeypatch):
    """β is chosen so that the slope of β (q/p) ė (ė² + δ²)^{(1−p/q)/2} at ė = 0, β (q/p) δ^{1−p/q}, is D = 2ζω_c: with
    ζ and δ moved off 1 (where a wrong factor or exponent of either would not show)."""
    monkeypatch.setattr(adaptive_ntsmc, "DAMPING_RATIO", 0.7)
    monkeypatch.setattr(adaptive_ntsmc, "REGULARIZATION_RAD_S", 0.5)
    values = AdaptiveNTSMC().default_values(design_by_hand())
    assert values["delta"].tolist() == [0.5, 0.5]
    slope = values["beta"] * 3 / 5 * 0.5 ** (1 - 5 / 3)
    assert np.allclose(slope, 2 * 0.7 * BANDWIDTH_BY_HAND, rtol=1e-12, atol=0)


def _feng_step(robot, q, v):
    """The ndo-ntsmc step's torque command at (q, q̇) against a zero reference, with T̂ = 0 (z = −L q̇)."""
    controller = build_controller(robot, "ndo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    state = -values["ndo_gain"] * v
    zeros = np.zeros(robot.dof)
    _, _, diagnostics, status = controller.step(q, v, zeros, zeros, zeros, state, controller.layout.pack(values))
    assert int(status) == 0
    return np.asarray(diagnostics).ravel()[-robot.dof:], values


@pytest.mark.parametrize("e, e_dot", [([0.0, 0.1], [0.0, 0.3]), ([0.1, 0.0], [0.3, 0.0])])
def test_feng_u2_acts_when_one_joint_sits_exactly_on_its_reference(e, e_dot):
    """D18 with s_i = ė_i = 0 on one joint: A has a zero row, u2 is still −Γ w‖s‖‖A‖/‖w‖² (not switched off)."""
    robot = load_robot(PAPER_URDF)
    q, v = np.array(e), np.array(e_dot)
    command, p = _feng_step(robot, q, v)
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    _, u1, u2 = feng_by_hand(p, mass_matrix, q, v, 2)
    assert np.linalg.norm(u2) == pytest.approx(p["gamma"][0])  # A of rank one: ‖u2‖ = Γ
    assert np.allclose(command, nle + u1 + u2, rtol=1e-12, atol=0)


def test_feng_u2_is_unchanged_by_a_scale_that_underflows_a_plain_evaluation():
    """u2 = −Γ w‖s‖‖A‖/‖w‖² is invariant under s → c s, A → d A: at ė = λ ė', e = λ^{5/3} e' with λ = 10⁻¹⁵⁰,
    s ≈ 10⁻²⁵⁰ and A ≈ 10⁻¹⁰⁰ (so ‖w‖² and det A² underflow unless scaled first), u2 equals that of (e', ė')."""
    robot = load_robot(PAPER_URDF)
    e, e_dot, scale = np.array([0.2, -0.1]), np.array([0.4, -0.7]), 1e-150
    q, v = scale ** (5 / 3) * e, scale * e_dot
    command, p = _feng_step(robot, q, v)
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    _, _, u2 = feng_by_hand(p, mass_matrix, e, e_dot, 2)
    assert np.allclose(command, nle + feng_u1(p, mass_matrix, v) + u2, rtol=1e-9, atol=0)


def test_feng_u2_keeps_its_direction_when_w_is_too_small_for_its_squares():
    """ė_1 = 0 makes A = C1 diag(|ė|^{β/α−1}) M0⁻¹ of rank one (row 2 only), so w = Aᵀs = s_2 A_2ᵀ and D18 is
    u2 = −Γ κ sign(s_2) A_2ᵀ/‖A_2‖ with κ = ‖s‖/|s_2|. With e = (0.1, 10⁻¹⁷⁰), ė = (0, 10⁻¹⁰²), s_2 ≈ 1.9·10⁻¹⁷⁰:
    even s scaled to unit max-norm leaves w ≈ 10⁻¹⁶⁹, whose squares underflow; κ ≈ 5·10¹⁶⁸ is capped at 10⁶,
    so u2 = −10⁶ Γ ŵ and the torque is the priority saturation of that command, not u2 = 0."""
    robot = load_robot(PAPER_URDF)
    q, v = np.array([0.1, 1e-170]), np.array([0.0, 1e-102])
    command, p = _feng_step(robot, q, v)
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    row = np.linalg.inv(mass_matrix)[1]
    u2 = -p["gamma"][0] * KAPPA_LIMIT * row / np.linalg.norm(row)  # sign(s_2) = +1
    feedback = feng_u1(p, mass_matrix, v) + u2
    assert np.allclose(command, nle + feedback, rtol=1e-12, atol=0)
    controller = build_controller(robot, "ndo-ntsmc")
    zeros = np.zeros(2)
    tau, *_ = controller.step(q, v, zeros, zeros, zeros, -p["ndo_gain"] * v, controller.layout.pack(p))
    assert np.allclose(np.asarray(tau).ravel(), priority_by_hand(nle, feedback, p["effort_limit"], mass_matrix),
                       rtol=1e-12)
    assert np.max(np.abs(np.asarray(tau))) == pytest.approx(p["effort_limit"].max())  # saturated


def test_feng_u2_is_zero_on_the_reference():
    """e = ė = 0: s = 0, A = 0, w = 0, so u2 = 0 (not 0/0) and the command is τ0 = G0(q)."""
    robot = load_robot(PAPER_URDF)
    q, v = np.array([0.3, -0.2]), np.zeros(2)
    controller = build_controller(robot, "ndo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    _, _, diagnostics, status = controller.step(q, v, q, v, np.zeros(2), np.zeros(2), controller.layout.pack(values))
    _, nle, _ = nominal_terms(robot, q, v)
    assert int(status) == 0 and np.allclose(np.asarray(diagnostics).ravel()[-2:], nle, rtol=1e-12, atol=0)


def test_feng_takes_c1_and_gamma_at_the_low_ends_of_their_ranges_and_not_an_ulp_below():
    """C1 from 1/SHAPE_BOUND, Γ from 0 N·m (u2 off): the range's ends, inclusive."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "ndo-ntsmc")
    layout, values = controller.layout, controller_values(robot, controller, 1e-3)
    low = {"c1": np.full(2, 1 / SHAPE_BOUND), "gamma": np.zeros(1)}
    assert_values({k: v for k, v in layout.check({**values, **low}, "cfg").items() if k in low}, low)
    for name, value in low.items():
        with pytest.raises(FdoPinError, match=f"^cfg: parameter '{name}' is outside its range"):
            layout.check({**values, name: np.nextafter(value, -np.inf)}, "cfg")


def test_a_gain_outside_its_range_is_a_bad_input_of_the_step_even_where_the_clip_would_be_finite():
    """k_P = 1e301 N·m/rad (outside its range, so refused by every fdo-pin edge, but a params vector a C caller
    can hand the step), and 1e8 rad of error make the command −inf while its clip to the limit is finite: the
    step itself refuses the gain, status BAD_INPUT and τ = 0."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "pd")
    params = controller.layout.pack({**controller_values(robot, controller, 1e-3), "kp": np.full(2, 1e301)})
    zeros = np.zeros(2)
    tau, _, diagnostics, status = controller.step(np.array([1e8, 0.0]), zeros, zeros, zeros, zeros, np.zeros(0), params)
    assert np.isneginf(np.asarray(diagnostics).ravel()[0])
    assert int(status) == STATUS_BAD_INPUT and np.all(np.asarray(tau) == 0.0)


class OverflowLaw(SpringLaw):
    """A law written in this test whose command ``τ_ff + τ_fb = 10³⁰⁸ + 10³⁰⁸`` overflows to +inf."""

    def torque(self, inputs):
        huge = 0 * inputs.q + 1e308
        return LawTorque(feedforward=huge, feedback=huge, signals={"stretch": inputs.q_ref - inputs.q})


class InfiniteNDO(NonlinearDisturbanceObserver):
    """The NDO with a next state of +inf (its estimate, and so the torque, untouched)."""

    def step(self, state, inputs):
        state_next, signals = super().step(state, inputs)
        return state_next + np.inf, signals


@pytest.mark.parametrize("law, observer", [(OverflowLaw(), None), (SpringLaw(), InfiniteNDO())])
def test_a_command_or_next_state_that_is_not_finite_gives_the_fault_status_where_the_clip_is_finite(law, observer):
    """The status tests the command and the observer's next state, not the clipped torque only: a command of +inf
    (clipped to the limit) or a next state of +inf (under a finite torque) give STATUS_BAD_COMMAND, τ = 0 and the
    state as it was."""
    robot = load_robot(PAPER_URDF)
    controller = build_step("overflow", TreeModel.from_robot(robot), law, observer)
    values = {**controller.default_values(design_by_hand()), **({"ndo_gain": [30.0, 50.0]} if observer else {}),
              "effort_limit": [40.0, 40.0]}  # every joint limited: the torque is clipped, finite
    values = controller.check(values, "test")
    state = controller.initial_state(np.array([0.1, -0.2]), values)
    zeros = np.zeros(2)
    tau, state_next, diagnostics, status = (np.asarray(x).ravel() for x in controller.step(
        np.array([0.1, 0.0]), np.array([0.1, -0.2]), zeros, zeros, zeros, state, controller.layout.pack(values)))
    assert not np.all(np.isfinite(diagnostics)) if observer is None else np.all(np.isfinite(diagnostics))
    assert status[0] == STATUS_BAD_COMMAND and np.all(tau == 0.0) and np.array_equal(state_next, state)


def test_the_finite_and_bound_tests_of_the_status():
    x, one = ca.SX.sym("x", 3), ca.SX.sym("one", 1)
    finite, within = numeric(all_finite(x), x), numeric(all_within(x, 2.0), x)
    assert finite([1e308, 1e308, -1e308]).tolist() == [1.0]  # the sum of huge finite entries must not overflow
    assert finite([1e-320, 0.0, -5.0]).tolist() == [1.0]
    assert finite([-1e308, -1e308, -1e308]).tolist() == [1.0]  # nor a negative one underflow to −inf
    assert finite([np.inf, -np.inf, 0.0]).tolist() == [0.0]  # opposite infinities: the sum is NaN
    for bad in (np.nan, np.inf, -np.inf):
        assert finite([0.0, bad, 1.0]).tolist() == [0.0] and within([0.0, bad, 1.0]).tolist() == [0.0]
        assert numeric(all_finite(one), one)([bad]).tolist() == [0.0]
    assert numeric(all_finite(ca.SX(0, 1)))().tolist() == [1.0]  # nothing to test: finite
    assert within([2.0, -2.0, 0.0]).tolist() == [1.0]  # |x| = bound is within
    assert within([2.0 + 1e-15, 0.0, 0.0]).tolist() == [0.0]


def test_the_switching_function_and_the_regularized_power():
    s, phi = ca.SX.sym("s"), ca.SX.sym("phi")
    switch = numeric(switching(s, phi), s, phi)
    for value in (-2.0, -1e-310, 0.0, 3e-320, 5.0):  # φ = 0: sgn(s) exactly, even for subnormal s
        assert switch(value, 0.0).tolist() == [np.sign(value)]
    for value, expected in ((0.2, 0.4), (-0.1, -0.2), (1.0, 1.0), (-3.0, -1.0)):  # φ = 0.5: sat(s/φ)
        assert switch(value, 0.5) == pytest.approx([expected], rel=1e-15, abs=0)
    x, exponent, delta = ca.SX.sym("x"), ca.SX.sym("a"), ca.SX.sym("d")
    power = numeric(regularized_power(x, exponent, delta), x, exponent, delta)
    for value in (-0.7, 0.0, 0.3, 2.5):
        assert power(value, 1 / 3, 0.5) == pytest.approx([value * (value**2 + 0.25) ** (-1 / 3)], rel=1e-14, abs=0)
        assert power(value, 1 / 3, 0.0) == pytest.approx([spow(value, 1 / 3)], rel=1e-14, abs=0)
    for value in (0.0, 1e-170, -3e-160, 0.4):  # δ whose square underflows: the exact power, finite
        assert power(value, 1 / 3, 1e-200) == pytest.approx([spow(value, 1 / 3)], rel=1e-14, abs=0)
    assert power(0.0, 1 / 3, 1e-150).tolist() == [0.0]  # the smallest smooth δ: (0 + 1e-300)^(-1/3) is finite
    # the exponent (a − 1)/2 rounded as the law rounds it: −1/3 is one ulp off, 3.8e-14 relative at 5e-300
    assert power(2e-150, 1 / 3, 1e-150) == pytest.approx([2e-150 * 5e-300 ** ((1 / 3 - 1) / 2)], rel=1e-14, abs=0)


def test_on_a_late_drive_the_observer_advances_with_the_torque_sent_d_samples_ago():
    """build_step with command_delay d = 3: the state carries the last d torques, newest first (zero at the start),
    and the NDO's nominal acceleration uses the oldest, τ_{k−d}, by hand; the torque itself is the same law."""
    robot = load_robot(PAPER_URDF)
    tree = TreeModel.from_robot(robot)
    late = build_step("spring-ndo", tree, SpringLaw(), NonlinearDisturbanceObserver(), command_delay=3)
    prompt = build_step("spring-ndo", tree, SpringLaw(), NonlinearDisturbanceObserver())
    assert late.state_size == prompt.state_size + 3 * 2
    assert build_step("spring", tree, SpringLaw(), None, command_delay=2).state_size == 0  # no observer: none kept
    values = late.check({**late.default_values(design_by_hand()), "ndo_gain": [30.0, 50.0]}, "test")
    params = late.layout.pack(values)
    assert np.array_equal(late.initial_state(np.array([0.5, 0.1]), values)[2:], np.zeros(6))
    state = late.initial_state(np.zeros(2), values)
    rng = np.random.default_rng(4)
    sent = []
    for _ in range(4):
        q, v, q_ref = rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.3, 0.3, 2)
        tau, state_next, _, status = (np.asarray(x).ravel() for x in late.step(q, v, q_ref, np.zeros(2), np.zeros(2),
                                                                                state, params))
        tau_prompt = np.asarray(prompt.step(q, v, q_ref, np.zeros(2), np.zeros(2), state[:2], params)[0]).ravel()
        assert status[0] == 0 and np.allclose(tau, tau_prompt, rtol=1e-14, atol=0)
        acting = sent[-3] if len(sent) >= 3 else np.zeros(2)  # τ_{k−3}; nothing was sent before the start
        _, expected_z = ndo_by_hand(values, state[:2], v, nominal_acceleration(robot, q, v, acting))
        assert np.allclose(state_next[:2], expected_z, rtol=1e-12, atol=1e-12)
        kept = [sent[-j] if len(sent) >= j else np.zeros(2) for j in (1, 2)]  # τ_{k−1}, τ_{k−2}
        assert np.array_equal(state_next[2:], np.concatenate([tau, *kept]))
        observed = np.asarray(late.observe(q, v, q_ref, np.zeros(2), tau, state, params)).ravel()
        assert np.array_equal(observed[2:], state_next[2:])  # the torques kept as the step keeps them
        assert np.allclose(observed[:2], expected_z, rtol=1e-12, atol=1e-12)  # advanced with τ_{k−3}, as the step
        assert np.allclose(observed, state_next, rtol=1e-14, atol=0)  # observe(τ_step) is the step's next state
        sent.append(tau)
        state = state_next


def test_priority_saturation_on_its_boundaries_by_hand():
    """M = [[2, 1], [1, 2]] unless diagonal. A feedforward exactly at its limit binds λ* to 0 (τ_2 = 3.5 from
    a*_2 = 7/3 with τ_1 = 10); a correction of exactly 1 binds too (λ* = 0.5, τ_2 = 0.25 − 0.4); λ* stops at 1
    where the one joint over is over by its feedforward alone (τ_1 = 12 − 1.5, clipped, not 12 − 2·1.5); a joint
    the whole correction takes exactly to its limit is not over (τ_2 = 5 − 5λ at λ = 1, not λ* · 10)."""
    function = _saturation_function(2)
    coupled, diagonal = np.array([[2.0, 1.0], [1.0, 2.0]]), np.eye(2)
    cases = [
        (coupled, [10.0, 0.0], [1.0, 4.0], [10.0, 10.0], [10.0, 3.5]),
        (coupled, [0.0, 0.0], [1.0, 0.1], [0.5, 10.0], [0.5, -0.15]),
        (diagonal, [12.0, 0.0], [-1.5, 1.0], [10.0, 10.0], [10.0, 1.0]),
        (coupled, [0.0, 0.0], [30.0, 10.0], [10.0, 10.0], [10.0, 0.0]),
    ]
    for mass_matrix, feedforward, feedback, limits, expected in cases:
        tau = np.asarray(function(feedforward, feedback, limits, mass_matrix)).ravel()
        assert np.allclose(tau, expected, rtol=1e-12, atol=1e-12), (feedforward, feedback, tau)
        assert np.allclose(tau, priority_by_hand(*map(np.asarray, (feedforward, feedback, limits)), mass_matrix),
                           rtol=1e-12, atol=1e-12)


def test_priority_saturation_with_the_asked_acceleration_given_equals_the_solved_one():
    """``asked = M⁻¹ τ_fb`` handed in (what a law in acceleration form gives the step) changes no torque
    of numpy's blocks on random coupled arms: the saturation solves for it only when it is not given."""
    from fdo_pin.control.controllers.base import priority_saturation

    n = 5
    ff, fb, limit, mass = (ca.SX.sym("ff", n), ca.SX.sym("fb", n), ca.SX.sym("limit", n), ca.SX.sym("M", n, n))
    given_asked = ca.Function("sat", [ff, fb, limit, mass],
                              [priority_saturation(ff, fb, limit, mass, asked=ca.solve(mass, fb))])
    for feedforward, feedback, lim, mass_matrix in _random_saturation_cases(n, 60, seed=11):
        tau = np.asarray(given_asked(feedforward, feedback, lim, mass_matrix)).ravel()
        assert np.allclose(tau, priority_by_hand(feedforward, feedback, lim, mass_matrix), rtol=1e-9, atol=1e-9 * lim)


class TorqueFormNTSMC(AdaptiveNTSMC):
    """The proposed law with its feedback handed over as the torque ``M0 a_fb``, not as ``a_fb``."""

    def torque(self, inputs):
        law = super().torque(inputs)
        return LawTorque(law.feedforward, ca.mtimes(inputs.mass_matrix, law.feedback_acceleration), law.signals)


@pytest.mark.parametrize("target", [str(PAPER_URDF), "panda"])
def test_a_law_in_acceleration_form_gives_the_step_of_its_torque_form(target, monkeypatch):
    """FDO-NTSMC with its feedback as ``a_fb`` (one product ``M0 (a_fb − Ω)``, no solve for ``a*``) and as the
    torque ``M0 a_fb`` (the step solves ``M0 a* = τ_fb``, one tree solve more) give the same torque, next state
    and diagnostics to rounding, saturating or not, and the same status on bad input."""
    robot = load_robot(target)
    ours = build_controller(robot, "fdo-ntsmc")
    tree, observer = TreeModel.from_robot(robot), ours.observer
    solves = []

    def counted(*args):
        solves.append(args)
        return tree_solve(*args)

    monkeypatch.setattr("fdo_pin.control.controllers.base.tree_solve", counted)
    build_step("acceleration-form", tree, AdaptiveNTSMC(), observer)
    in_acceleration_form = len(solves)
    theirs = build_step("torque-form", tree, TorqueFormNTSMC(), observer)
    assert len(solves) - in_acceleration_form == in_acceleration_form + 1
    monkeypatch.undo()
    values = ours.layout.pack(controller_values(robot, ours, 1e-3))
    rng = np.random.default_rng(7)
    n, saturated = robot.dof, 0
    for case in range(40):
        q = robot.sample_configuration(rng)
        spread = 0.003 if case % 2 else 0.3  # within the limits, and far past them
        v = rng.normal(0, 1, n)
        q_ref, v_ref = q + rng.normal(0, spread, n), v + rng.normal(0, spread, n)
        state = np.asarray(ours.initial(v, values)[0]).ravel() + rng.normal(0, spread, ours.state_size)
        if case == 39:
            q[0] = np.nan
        args = (q, v, q_ref, v_ref, rng.normal(0, spread, n), state, values)
        mine, other = ([np.asarray(x).ravel() for x in c.step(*args)] for c in (ours, theirs))
        assert mine[3][0] == other[3][0] == (STATUS_BAD_INPUT if case == 39 else 0)
        for a, b in zip(mine[:3], other[:3]):  # the NaN input's diagnostics are NaN in both
            assert np.allclose(a, b, rtol=1e-9, atol=1e-9 * np.nanmax(np.abs(b)), equal_nan=True)
        saturated += bool(np.any(np.abs(mine[0]) >= values[ours.layout.offsets()["effort_limit"]] * (1 - 1e-12)))
    assert 5 < saturated < 35  # both regimes were drawn


def test_a_law_torque_needs_exactly_one_form_of_feedback():
    x = ca.SX.sym("x", 2)
    for feedback, acceleration in ((None, None), (x, x)):
        with pytest.raises(FdoPinError) as refused:
            LawTorque(x, feedback, {}, acceleration)
        assert str(refused.value) == "LawTorque: needs exactly one of feedback (N·m) and feedback_acceleration (rad/s²)"


def test_priority_saturation_hands_its_solver_spd_matrices_only():
    """The solves go through ``spd_solve`` on SPD matrices (M0 and ``P_S M0 P_S + P_U``): a Cholesky
    solve, NaN on any other matrix, gives the torques of numpy's blocks on random coupled arms."""
    def cholesky_solve(matrix, rhs):
        upper = ca.chol(matrix)  # matrix = Rᵀ R; a negative pivot is a NaN
        return ca.solve(upper, ca.solve(upper.T, rhs))

    n = 4
    function = _saturation_function(n, cholesky_solve)
    partial = 0
    for feedforward, feedback, lim, mass_matrix in _random_saturation_cases(n, 40, seed=5):
        tau = np.asarray(function(feedforward, feedback, lim, mass_matrix)).ravel()
        assert np.allclose(tau, priority_by_hand(feedforward, feedback, lim, mass_matrix), rtol=1e-9, atol=1e-9 * lim)
        over = np.abs(feedforward + feedback) > lim
        partial += bool(0 < over.sum() < n)
    assert partial > 10
