"""Controller steps against hand-written numpy evaluations of the paper's equations."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pinocchio as pin
import pytest
from conftest import PAPER_URDF, tree_urdf
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdo_pin.catalog import example_robot_data_dir
from fdo_pin.controllers import REGISTRY, build_controller
from fdo_pin.design import design_point
from fdo_pin.errors import FdoPinError
from fdo_pin.gains import controller_values
from fdo_pin.robot import load_robot
from fdo_pin.scenarios import make_scenario


def spow(x, a):
    return np.sign(x) * np.abs(x) ** a


def nominal_terms(robot, q, v):
    model, data = robot.model, robot.model.createData()
    mass_matrix = pin.crba(model, data, q)
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    return mass_matrix, pin.nonLinearEffects(model, data, q, v).copy(), pin.computeGeneralizedGravity(model, data, q).copy()


def fuzzy_basis(kind, q, v, centres, widths):
    """Ξ (R×n) by hand: Gaussian sets, product inference, normalization (eq. 6)."""
    n = q.size
    x = np.concatenate([q, v])
    memberships = np.exp(-(((x[:, None] - centres.reshape(2 * n, -1)) / widths[:, None]) ** 2))

    def product(rows):
        firing = np.ones(1)
        for row in rows:
            firing = np.outer(firing, row).reshape(-1)
        return firing / firing.sum()

    if kind == "full-state":
        column = product(memberships)
        return np.tile(column[:, None], (1, n))
    return np.stack([product([memberships[i], memberships[n + i]]) for i in range(n)], axis=1)


def hand_fdo_ntsmc(robot, p, kind, q, v, q_ref, v_ref, a_ref, mu, weights):
    """Eqs. 16–22 (torque form), eqs. 6, 7, 12 and D10, forward Euler with the newest innovation."""
    e, e_dot = q - q_ref, v - v_ref
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    nle = nle + p["friction_viscous"] * v_ref + p["friction_coulomb"] * np.tanh(v_ref / 0.01)  # D̂(q̇_ref)
    gh, pq = p["exp_g"][0] / p["exp_h"][0], p["exp_p"][0] / p["exp_q"][0]
    s = e + spow(e, gh) / p["alpha"] + spow(e_dot, pq) / p["beta"]
    power = (e_dot * (e_dot**2 + p["delta"] ** 2) ** ((1 - pq) / 2)) if np.all(p["delta"] > 0) else spow(e_dot, 2 - pq)
    equivalent = p["beta"] / pq * power * (1 + gh / p["alpha"] * np.abs(e) ** (gh - 1))
    norm = min(np.abs(e).sum(), p["error_norm_limit"][0])
    switch = np.clip(s / p["phi"], -1, 1) if np.all(p["phi"] > 0) else np.sign(s)
    reaching = p["epsilon"] / (1 + p["c"] * norm) * switch + (p["k"] + p["c"] * norm) * s
    on_reference = p["basis_on_reference"][0] == 1  # Ξ(x_d) by default, Ξ(x) as eq. 6 prints it on the paper arm
    basis = fuzzy_basis(kind, *((q_ref, v_ref) if on_reference else (q, v)), p["fuzzy_centres"], p["fuzzy_widths"])
    varsigma = v - mu
    weights_next = weights + p["control_period"] * p["eta"] * basis * varsigma[None, :]
    norms = np.linalg.norm(weights_next, axis=0)
    weights_next *= np.minimum(1, p["weight_bound"] / norms)[None, :]
    omega = (weights_next * basis).sum(axis=0)
    feedforward, feedback = mass_matrix @ (a_ref - omega) + nle, -mass_matrix @ (equivalent + reaching)
    tau_command = feedforward + feedback
    tau = directional_by_hand(feedforward, feedback, p["effort_limit"])
    nominal_acceleration = np.linalg.solve(mass_matrix, tau - nle)  # f0 + b0 u with D̂(q̇_ref) in the model
    mu_next = mu + p["control_period"] * (p["sigma"] * varsigma + nominal_acceleration + omega)
    return tau, np.concatenate([mu_next, weights_next.reshape(-1, order="F")]), np.concatenate(
        [s, omega, np.linalg.norm(weights_next, axis=0), tau_command])


def directional_by_hand(feedforward, feedback, limit):
    """The largest λ in [0, 1] with |ff + λ fb| ≤ L on every joint whose |ff| ≤ L, then a clip."""
    scale = 1.0
    for ff, fb, bound in zip(feedforward, feedback, limit):
        if abs(ff) <= bound and fb != 0:
            scale = min(scale, (bound - np.sign(fb) * ff) / abs(fb))
    return np.clip(feedforward + max(scale, 0.0) * feedback, -limit, limit)


@pytest.mark.parametrize("target, scenario_name", [(str(PAPER_URDF), "paper"), ("panda", "stress")])
def test_one_fdo_ntsmc_step_equals_a_hand_written_numpy_evaluation(target, scenario_name):
    robot = load_robot(target)
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    kind = controller.observer.rule_base.kind
    rng = np.random.default_rng(5)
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


def test_paper_arm_uses_the_paper_gains_and_full_state_rule_base():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    assert controller.observer.rule_base.kind == "full-state" and controller.observer.rule_base.rules == 81
    assert values["epsilon"].tolist() == [0.3, 0.3] and values["phi"].tolist() == [0.0, 0.0]
    assert values["sigma"].tolist() == [250.0, 250.0] and values["eta"].tolist() == [2e5, 2e5]


def test_default_gains_are_torque_scaled_by_the_inertia_over_the_range():
    robot = load_robot("panda")
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
    inertia = design_point(robot, 1e-3).inertia_scale
    assert np.allclose(values["epsilon"] * inertia, 5.0)  # ε_i = ε_τ / M0_ii
    # ω_i = min(0.3/h, (½ τ_max / (M0_ii · 3 mrad))^½): heavy joints are bounded by their actuator
    omega = np.minimum(300.0, np.sqrt(0.5 * robot.effort_limit / (inertia * 3e-3)))
    assert np.any(omega < 300.0) and np.any(omega == 300.0)
    assert np.allclose(values["k"], 0.5 * omega**2) and np.allclose(values["phi"], 2 * values["epsilon"] / omega**2)
    assert np.allclose(values["friction_coulomb"], robot.coulomb_friction)  # the declared friction, fed forward
    assert controller.observer.rule_base.kind == "per-joint"


def test_feng_pd_and_computed_torque_laws_by_hand():
    robot = load_robot(PAPER_URDF)
    rng = np.random.default_rng(2)
    q, v, q_ref, v_ref, a_ref = (rng.normal(size=2) for _ in range(5))
    e, e_dot = q - q_ref, v - v_ref
    mass_matrix, nle, gravity = nominal_terms(robot, q, v)
    scenario = make_scenario(robot, "paper")

    def step(name):
        controller = build_controller(robot, name)
        values = controller_values(robot, controller, scenario.dt)
        state = np.zeros(controller.state_size)
        tau, _, diagnostics, _ = controller.step(q, v, q_ref, v_ref, a_ref, state, controller.layout.pack(values))
        return np.asarray(tau).ravel(), np.asarray(diagnostics).ravel(), values

    limit = np.full(2, 100.0)
    tau, _, p = step("pd")
    assert np.allclose(tau, directional_by_hand(np.zeros(2), -p["kp"] * e - p["kd"] * e_dot, limit))
    tau, _, p = step("computed-torque")
    omega, zeta = p["natural_frequency"], p["damping_ratio"]
    feedback = -mass_matrix @ (2 * zeta * omega * e_dot + omega**2 * e)
    assert np.allclose(tau, directional_by_hand(mass_matrix @ a_ref + nle, feedback, limit))
    _, diagnostics, p = step("ndo-ntsmc")
    ratio = p["exp_beta"][0] / p["exp_alpha"][0]
    s = e + p["c1"] * spow(e_dot, ratio)
    u1 = -mass_matrix @ (spow(e_dot, 2 - ratio) / p["c1"]) / ratio
    a_matrix = np.diag(p["c1"] * np.abs(e_dot) ** (ratio - 1)) @ np.linalg.inv(mass_matrix)
    w = a_matrix.T @ s
    u2 = -p["gamma"][0] * w * np.linalg.norm(s) * np.linalg.norm(a_matrix, 2) / (w @ w)
    estimate = np.zeros(2) + p["ndo_gain"] * v  # T̂ = z + L q̇ with the state z = 0 (D21)
    expected = nle + mass_matrix @ a_ref + u1 + u2 - mass_matrix @ estimate  # D20
    assert np.allclose(diagnostics[:2], s)
    assert np.allclose(diagnostics[2:4], estimate)
    assert np.allclose(diagnostics[4:6], expected)  # unsaturated command


def test_the_weight_projection_puts_every_column_back_on_its_bound():
    """D10: a column of Ŵ beyond m_w is rescaled onto ‖ŵ_i‖ = m_w, one inside is left alone."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, 1e-3)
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
    e, e_dot = q - q_ref, v - v_ref
    mass_matrix, nle, _ = nominal_terms(robot, q, v)
    ratio = p["exp_beta"][0] / p["exp_alpha"][0]
    s = e + p["c1"] * spow(e_dot, ratio)
    u1 = -mass_matrix @ (spow(e_dot, 2 - ratio) / p["c1"]) / ratio
    a_matrix = np.diag(p["c1"] * np.abs(e_dot) ** (ratio - 1)) @ np.linalg.inv(mass_matrix)
    w = a_matrix.T @ s
    u2 = -p["gamma"][0] * w * np.linalg.norm(s) * np.linalg.norm(a_matrix, "fro") / (w @ w)
    state = np.zeros(6)  # z = 0: T̂ = L q̇
    _, _, diagnostics, _ = controller.step(q, v, q_ref, v_ref, a_ref, state, controller.layout.pack(p))
    expected = nle + mass_matrix @ a_ref + u1 + u2 - mass_matrix @ (p["ndo_gain"] * v)
    assert np.allclose(np.asarray(diagnostics).ravel()[12:18], expected, rtol=1e-10)


def test_pd_gravity_compensation_adds_plus_g0():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "pd")
    values = controller_values(robot, controller, 1e-3, {"gravity_compensation": 1}, "test")
    q, v = np.array([0.3, -0.4]), np.array([0.1, 0.2])
    _, _, gravity = nominal_terms(robot, q, v)
    _, _, diagnostics, _ = controller.step(q, v, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(0),
                                           controller.layout.pack(values))
    expected = gravity - values["kp"] * q - values["kd"] * v
    assert np.allclose(np.asarray(diagnostics).ravel(), expected, rtol=1e-12)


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


def test_directional_saturation_keeps_the_feedforward_and_scales_the_feedback():
    import casadi as ca

    from fdo_pin.controllers.base import directional_saturation

    ff, fb = ca.SX.sym("ff", 3), ca.SX.sym("fb", 3)
    function = ca.Function("sat", [ff, fb], [directional_saturation(ff, fb, ca.DM([10.0, 10.0, np.inf]))])
    cases = [
        ([1.0, -2.0, 0.0], [4.0, 3.0, 100.0], [5.0, 1.0, 100.0]),  # within limits: unchanged
        ([5.0, 0.0, 0.0], [10.0, -2.0, 7.0], [10.0, -1.0, 3.5]),  # joint 1 allows λ = 0.5
        ([12.0, 0.0, 0.0], [1.0, 20.0, 1.0], [10.0, 10.0, 0.5]),  # joint 1's ff alone is over: clipped
    ]
    for feedforward, feedback, expected in cases:
        assert np.allclose(np.asarray(function(feedforward, feedback)).ravel(), expected)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"exp_p": 4}, "positive odd integer"),
        ({"exp_p": 7, "exp_q": 3}, "1 < p/q < 2"),
        ({"exp_g": 5, "exp_h": 3}, "g/h > p/q"),
        ({"epsilon": -1.0}, "non-negative"),
        ({"sigma": 0.0}, "must be positive"),
        ({"k": float("nan")}, "NaN"),
        ({"alpha": [1.0, 2.0, 3.0]}, "needs 2 value"),
        ({"nonsense": 1.0}, "unknown parameter"),
        ({"sigma": 2500.0}, "unstable at the control period"),
    ],
)
def test_invalid_gains_are_refused(overrides, message):
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    with pytest.raises(FdoPinError, match=message):
        controller_values(robot, controller, 1e-3, overrides, "test.toml")


def test_an_adaptation_gain_stable_only_near_the_sets_is_accepted_with_a_note():
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, "fdo-ntsmc")
    with pytest.warns(UserWarning, match=r"stable only while ‖ξ‖² < 0.62"):
        controller_values(robot, controller, 4e-3)  # the paper's η = 2e5 at 4 ms: 4 − 2·1 over 3.2
    with pytest.warns(UserWarning, match=r"stable only while ‖ξ‖² < 0.88"):
        controller_values(robot, controller, 1e-3, {"eta": 4e6}, "test.toml")  # (4 − 0.5)/4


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
# or the fuzzy sets, and for any finite observer state (issue 8, item 2).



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
def _built(target, name):
    robot = _robot(target)
    controller = build_controller(robot, name)
    return robot, controller, controller.layout.pack(controller_values(robot, controller, 1e-3))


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
    """Issue 8 item 5: with the paper's φ = δ = 0, ė = 1e-200 gave −inf (0^(−1/3) after x² underflowed)."""
    robot, controller, params = _built("paper_2dof", name)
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
