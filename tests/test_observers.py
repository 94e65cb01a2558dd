"""Observer dynamics: initial states, the NDO's first-order estimate, and the FDO's convergence."""

from __future__ import annotations

import warnings
from dataclasses import replace

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from by_hand import assert_values, fdo_mu_next, fdo_weights, fuzzy_basis, ndo_by_hand
from conftest import PAPER_URDF, design_by_hand

from fdo_pin.campaigns.paper import PAPER_GAINS, paper_gains
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.fuzzy import RuleBase, default_sets
from fdo_pin.control.gains import controller_values
from fdo_pin.control.observers import (
    FuzzyDisturbanceObserver,
    NonlinearDisturbanceObserver,
    ObserverInputs,
)
from fdo_pin.control.parameters import ParameterLayout
from fdo_pin.errors import FdoPinError
from fdo_pin.model.robot import load_robot


def _setup(name):
    """The paper arm under the paper's gains: no friction fed forward, as the plants below have none."""
    robot = load_robot(PAPER_URDF)
    controller = build_controller(robot, name)
    values = controller_values(robot, controller, 1e-3, paper_gains(), PAPER_GAINS)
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


def _observer_by_itself(observer, values, dof=2):
    """``(state, q, q̇, q_ref, q̇_ref, f0 + b0 u) -> (Ω, state_next, *diagnostics after Ω)`` of ``observer`` alone,
    numerically."""
    layout = ParameterLayout(observer.parameters(dof), dof)
    state, q, v, q_ref, v_ref, acceleration = (ca.SX.sym(label, size) for label, size in (
        ("state", observer.state_size(dof)), ("q", dof), ("v", dof), ("q_ref", dof), ("v_ref", dof), ("a0", dof)))
    params, dt = ca.SX.sym("params", layout.size), ca.SX.sym("dt")
    inputs = ObserverInputs(q, v, q_ref, v_ref, acceleration, dt, layout.symbols(params))
    state_next, signals = observer.step(state, inputs)
    function = ca.Function("observer", [state, q, v, q_ref, v_ref, acceleration, dt, params],
                           [observer.estimate(state, inputs), state_next, *signals.values()])
    packed = layout.pack({name: values[name] for name in layout.offsets()})
    return lambda *x: [np.asarray(y).ravel() for y in function(*x, values["control_period"][0], packed)]


def test_the_ndo_step_by_itself_is_forward_euler_of_d21():
    values = {"control_period": np.array([2e-3]), "ndo_gain": np.array([30.0, 50.0])}
    z, v, acceleration = np.array([1.5, -2.0]), np.array([0.5, 0.1]), np.array([-3.0, 7.0])  # f0 + b0 u ≠ −T̂
    estimate, z_next = _observer_by_itself(NonlinearDisturbanceObserver(), values)(
        z, np.zeros(2), v, np.ones(2), -v, acceleration)  # the references play no part in D21
    expected_estimate, expected_z = ndo_by_hand(values, z, v, acceleration)
    assert np.allclose(estimate, expected_estimate, rtol=1e-15, atol=0)
    assert np.allclose(z_next, expected_z, rtol=1e-14, atol=0)


@pytest.mark.parametrize("normalized", [0.0, 1.0])  # eq. 12 as printed, or its rate divided by ‖ξ_i‖²
@pytest.mark.parametrize("on_reference", [0.0, 1.0])  # Ξ(q, q̇) as eq. 6 prints it, or Ξ(q_ref, q̇_ref)
def test_the_fdo_step_by_itself_is_eqs_7_and_12_with_the_d10_projection_below_and_above_the_bound(on_reference,
                                                                                                normalized):
    rule_base = RuleBase("per-joint", 2)
    values = {"control_period": np.array([2e-3]), "sigma": np.array([200.0, 300.0]), "eta": np.array([4e4, 9e4]),
              "weight_bound": np.array([0.5, 0.5]),  # below 1: a projection that divides by max(‖ŵ‖, 1) would show
              "basis_on_reference": np.array([on_reference]), "normalized_adaptation": np.array([normalized]),
              **default_sets(np.array([-1.0, 0.2]), np.array([1.0, 1.4]), np.array([0.5, 0.1]))}
    rng = np.random.default_rng(7)
    weights = np.stack([rng.normal(0, 0.05, 9), rng.normal(0, 1.0, 9)], axis=1)  # ‖ŵ_1‖ < 0.5 < ‖ŵ_2‖
    q, v, acceleration = np.array([0.3, 0.9]), np.array([0.2, -0.05]), np.array([1.0, -2.0])
    q_ref, v_ref = np.array([-0.4, 1.2]), np.array([0.3, 0.08])  # far enough from (q, q̇) for Ξ to differ
    mu = v - np.array([1e-3, -1e-3])  # ς = 10⁻³ rad/s
    state = np.concatenate([mu, weights.reshape(-1, order="F")])
    omega, state_next, weight_norm = _observer_by_itself(FuzzyDisturbanceObserver(rule_base), values)(
        state, q, v, q_ref, v_ref, acceleration)
    varsigma, _, weights_next, expected_omega = fdo_weights(values, "per-joint", q, v, q_ref, v_ref, mu, weights)
    norms = np.linalg.norm(weights_next, axis=0)
    assert norms[0] < 0.5 and norms[1] == pytest.approx(0.5, rel=1e-12)  # one column inside, one projected
    assert np.allclose(omega, expected_omega, rtol=1e-12, atol=0)
    mu_next = fdo_mu_next(values, mu, varsigma, acceleration, expected_omega)
    assert np.allclose(state_next[:2], mu_next, rtol=1e-12, atol=0)
    assert np.allclose(state_next[2:], weights_next.reshape(-1, order="F"), rtol=1e-12, atol=0)  # ŵ ~ 2e-4
    assert np.allclose(weight_norm, norms, rtol=1e-12, atol=0)


def test_the_normalized_fdo_rate_divides_by_the_squared_norm_of_a_basis_spread_over_every_rule():
    """Sets far wider than their spacing: every rule fires almost alike, ‖ξ_i‖² ≈ 1/R (its floor), and the
    rate h η ς ξ_i / ‖ξ_i‖² is eq. 12's normalized form by hand, ‖ξ_i‖² summed in numpy."""
    values = {"control_period": np.array([2e-3]), "sigma": np.array([200.0, 300.0]), "eta": np.array([4e4, 9e4]),
              "weight_bound": np.array([1e3, 1e3]), "basis_on_reference": np.array([0.0]),
              "normalized_adaptation": np.array([1.0]),
              **default_sets(np.array([-1.0, 0.2]), np.array([1.0, 1.4]), np.array([0.5, 0.1]))}
    values["fuzzy_widths"] = 100 * values["fuzzy_widths"]
    q, v, mu = np.array([0.3, 0.9]), np.array([0.2, -0.05]), np.array([0.1, 0.05])
    weights = np.zeros((9, 2))
    _, state_next, _ = _observer_by_itself(FuzzyDisturbanceObserver(RuleBase("per-joint", 2)), values)(
        np.concatenate([mu, weights.reshape(-1)]), q, v, q, v, np.zeros(2))
    _, basis, weights_next, _ = fdo_weights(values, "per-joint", q, v, q, v, mu, weights)
    assert np.all(np.sum(basis**2, axis=0) < 1.01 / 9)  # spread: the floor 1/R nearly reached
    assert np.allclose(state_next[2:], weights_next.reshape(-1, order="F"), rtol=1e-12, atol=0)


def test_default_observer_gains_follow_the_design_point_by_hand():
    design = design_by_hand()  # h = 2 ms; acceleration authority (4, 300) rad/s²; the sets of test_fuzzy's hand case
    full = FuzzyDisturbanceObserver.for_robot(2)  # 81 rules: m_w = max(100, 2 · 9 · authority)
    assert_values(full.default_values(design), {
        "sigma": [250.0, 250.0], "eta": [150_000.0, 150_000.0], "weight_bound": [100.0, 5400.0],  # 0.6/h²
        "basis_on_reference": [1.0],  # Ξ on the reference by default
        "normalized_adaptation": [1.0],  # on the ideal drive, y = h²η‖ξ‖²/‖ξ‖² = 0.6 in every state
        "fuzzy_centres": [-1.0, 0.0, 1.0, 0.2, 0.8, 1.4, -0.5, 0.0, 0.5, -0.1, 0.0, 0.1],
        "fuzzy_widths": [0.8, 0.48, 0.4, 0.08]})
    five = FuzzyDisturbanceObserver(RuleBase("per-joint", 2, sets=5))  # 25 rules: m_w = max(100, 2 · 5 · authority)
    assert_values(five.default_values(design), {
        "sigma": [250.0, 250.0], "eta": [150_000.0, 150_000.0], "weight_bound": [100.0, 3000.0],
        "basis_on_reference": [1.0], "normalized_adaptation": [1.0],
        "fuzzy_centres": [-1.0, -0.5, 0.0, 0.5, 1.0, 0.2, 0.5, 0.8, 1.1, 1.4,
                          -0.5, -0.25, 0.0, 0.25, 0.5, -0.1, -0.05, 0.0, 0.05, 0.1],
        "fuzzy_widths": [0.4, 0.24, 0.2, 0.04]})
    assert_values(NonlinearDisturbanceObserver().default_values(design), {"ndo_gain": [65.0, 65.0]})
    slowed = replace(design, observer_period=4e-3, command_delay=2, drive={"latency_s": 0.004})  # slows the observer
    assert_values({key: full.default_values(slowed)[key] for key in ("sigma", "eta")},
                  {"sigma": [125.0, 125.0], "eta": [62_500.0, 62_500.0]})
    late = replace(design, command_delay=1, drive={"latency_s": 0.002})  # one sample late at h_o = h: h²η = 1
    assert_values({key: full.default_values(late)[key] for key in ("sigma", "eta", "normalized_adaptation")},
                  {"sigma": [250.0, 250.0], "eta": [250_000.0, 250_000.0], "normalized_adaptation": [0.0]})
    rippled = replace(design, drive={"latency_s": 0.001, "torque_noise": 0.3})  # half a sample late, d = 0, h_o = h
    assert_values({key: full.default_values(rippled)[key] for key in ("sigma", "eta", "normalized_adaptation")},
                  {"sigma": [250.0, 250.0], "eta": [250_000.0, 250_000.0],  # any real drive: h²η = 1, eq. 12 as printed
                   "normalized_adaptation": [0.0]})


@pytest.mark.parametrize("normalized", [0.0, 1.0])  # eq. 12 as printed, or its rate divided by ‖ξ‖² (the default)
@pytest.mark.parametrize("outside", [True, False])  # far outside the sets (‖ξ‖² = 1), their middle (‖ξ‖² ≈ 0.29)
def test_the_default_fdo_error_follows_its_characteristic_polynomial_with_no_pole_left_of_the_imaginary_axis(
        outside, normalized):
    """The observer alone (its own step) on the Euler plant q̇_{k+1} = q̇_k + h T_d: the estimate's error
    ε_k = Ω_k − T_d obeys ε_{k+1} = (2 − x − y) ε_k − (1 − x) ε_{k−1} with x = hσ, y = h²η‖ξ‖² (the module
    docstring's loop; y = h²η in every state when the rate is normalized), and the default η = 0.6/h² keeps its
    poles at (2 − x − y)/2 ± j·√((1 − x) − ((2 − x − y)/2)²) = 0.45 ± 0.55j for every ξ once normalized."""
    design = design_by_hand()
    observer = FuzzyDisturbanceObserver(RuleBase("per-joint", 2))
    values = {"control_period": np.array([design.control_period]), **observer.default_values(design),
              "normalized_adaptation": np.array([normalized])}
    h, sigma, eta = design.control_period, values["sigma"][0], values["eta"][0]
    step = _observer_by_itself(observer, values)
    td, v = np.array([3.0, -2.0]), np.zeros(2)
    widths = values["fuzzy_widths"]  # q_1, q_2, q̇_1, q̇_2; 10 widths beyond the outer sets: the others' share < e⁻⁸⁰
    q_ref = design.position_high + 10 * widths[:2] if outside else 0.5 * (design.position_low + design.position_high)
    v_ref = design.speed_max + 10 * widths[2:] if outside else np.zeros(2)
    state = np.zeros(observer.state_size(2))
    basis = fuzzy_basis("per-joint", q_ref, v_ref, values["fuzzy_centres"], values["fuzzy_widths"])
    xi2 = np.sum(basis**2, axis=0)
    assert np.allclose(xi2, 1.0) if outside else np.all((0.2 < xi2) & (xi2 < 0.35))
    errors = []
    for _ in range(40):
        omega, state = step(state, q_ref, v, q_ref, v_ref, np.zeros(2))[:2]
        errors.append(omega - td)
        v = v + h * td
    errors = np.array(errors)
    x, y = h * sigma, h**2 * eta * (1.0 if normalized else xi2)
    predicted = (2 - x - y) * errors[1:-1] - (1 - x) * errors[:-2]
    assert np.allclose(errors[2:], predicted, rtol=0, atol=1e-9 * np.abs(td).max())
    assert np.abs(errors[-1]).max() < 1e-4 * np.abs(td).max()  # |λ| = √(1 − x) = 0.71 per sample

    def poles(y):
        return np.roots([1.0, -(2 - x - y), 1 - x])

    assert np.allclose(np.sort_complex(poles(h**2 * eta)), [0.45 - 1j * np.sqrt(0.2975), 0.45 + 1j * np.sqrt(0.2975)])
    assert np.all(poles(2.5 * h**2 * eta).real >= -1e-12)  # within the half plane Re λ ≥ 0 up to h²η = 2 − hσ ...
    assert np.any(poles(2.51 * h**2 * eta).real < 0)  # ... beyond it a pole left of the axis (alternating error)


def test_observer_gains_at_the_edge_of_stability_are_refused_or_noted_naming_the_input():
    """FDO: hσ ≥ 2 is refused, h²η ≥ 4 − 2hσ noted as printed and refused normalized (module docstring); NDO:
    hL ≥ 2 refused (h = 0.5 s: exact)."""
    fdo, ndo = FuzzyDisturbanceObserver.for_robot(2), NonlinearDisturbanceObserver()
    h, printed = np.array([0.5]), {"normalized_adaptation": np.array([0.0])}
    with pytest.raises(FdoPinError) as refused:
        fdo.validate({"control_period": h, "sigma": np.array([1.0, 4.0]), "eta": np.ones(2), **printed}, "test.toml")
    assert str(refused.value) == ("test.toml: sigma = [1.0, 4.0] makes the FDO unstable at the control period 0.5 s "
                                  "(it needs h·sigma < 2)")
    with pytest.warns(UserWarning) as noted:  # hσ = 0.5, h²η = 3 = 4 − 2hσ on joint 1
        fdo.validate({"control_period": h, "sigma": np.ones(2), "eta": np.array([12.0, 1.0]), **printed}, "test.toml")
    assert str(noted[0].message) == (
        "test.toml: eta = [12.0, 1.0] at the control period 0.5 s keeps the FDO stable only while ‖ξ‖² < 1, i.e. near "
        "the fuzzy sets (stable everywhere needs h²·eta < 4 − 2·h·sigma)")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fdo.validate({"control_period": h, "sigma": np.ones(2), "eta": np.array([11.6, 1.0]), **printed},
                     "test.toml")  # 2.9 < 3
        fdo.validate({"control_period": h, "sigma": np.ones(2), "eta": np.array([11.6, 1.0]),
                      "normalized_adaptation": np.array([1.0])}, "test.toml")
        ndo.validate({"control_period": h, "ndo_gain": np.array([3.9, 1.0])}, "test.toml")
    with pytest.raises(FdoPinError) as refused:  # normalized, y = h²η = 3 in every state: unstable everywhere
        fdo.validate({"control_period": h, "sigma": np.ones(2), "eta": np.array([12.0, 1.0]),
                      "normalized_adaptation": np.array([1.0])}, "test.toml")
    assert str(refused.value) == ("test.toml: eta = [12.0, 1.0] makes the FDO with normalized_adaptation = 1 unstable "
                                  "at the control period 0.5 s (it needs h²·eta < 4 − 2·h·sigma)")
    with pytest.raises(FdoPinError) as refused:
        ndo.validate({"control_period": h, "ndo_gain": np.array([4.0, 1.0])}, "test.toml")
    assert str(refused.value) == ("test.toml: ndo_gain = [4.0, 1.0] makes the NDO unstable at the control period "
                                  "0.5 s (it needs h·ndo_gain < 2)")


@pytest.mark.parametrize("kind", ["per-joint", "full-state"])
def test_the_fdo_finiteness_witness_is_finite_exactly_when_the_next_state_is(kind):
    """The step's status tests ``(μ_{k+1}, ‖ŵ_i,k+1‖)`` in place of the whole next state: on states holding a
    NaN or ±Inf anywhere (μ, one weight), on a non-finite nominal acceleration (only μ_{k+1} sees it), and on
    accepted ones up to STATE_BOUND, the two are finite together."""
    n = 2
    observer = FuzzyDisturbanceObserver(RuleBase(kind, n))
    layout = ParameterLayout(observer.parameters(n), n)
    design = design_by_hand()
    values = {**observer.default_values(replace(design, drive={})), "control_period": np.array([1e-3])}
    q, v, q_ref, v_ref, nominal = (ca.SX.sym(name, n) for name in ("q", "v", "q_ref", "v_ref", "a"))
    state, params = ca.SX.sym("state", observer.state_size(n)), ca.SX.sym("params", layout.size)
    p = layout.symbols(params)
    p["control_period"] = ca.SX(1e-3)
    state_next, signals = observer.step(state, ObserverInputs(q, v, q_ref, v_ref, nominal, p["control_period"], p))
    function = ca.Function("fdo", [q, v, q_ref, v_ref, nominal, state, params],
                           [state_next, observer.finiteness_witness(state_next, signals)])
    packed = layout.pack({name: values[name] for name in (parameter.name for parameter in layout.parameters)})
    rng = np.random.default_rng(2)
    outcomes = set()
    for case in range(60):
        x = [rng.normal(0, 1, n) for _ in range(5)]
        entries = rng.normal(0, 1e15 if case % 3 == 0 else 10, observer.state_size(n))
        if case % 2:
            entries[rng.integers(0, entries.size)] = rng.choice([np.nan, np.inf, -np.inf])
        elif case % 4 == 2:
            x[4][rng.integers(0, n)] = rng.choice([np.nan, np.inf, -np.inf])
        following, witness = (np.asarray(out).ravel() for out in function(*x, entries, packed))
        assert np.all(np.isfinite(following)) == np.all(np.isfinite(witness))
        outcomes.add(bool(np.all(np.isfinite(following))))
    assert outcomes == {True, False}
