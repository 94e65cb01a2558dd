"""The plant: RK4 and IMEX accuracy, the implicit friction solve, the external table, the true-model
mismatch, and the substep rules."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from conftest import PAPER_URDF

from fdo_pin.errors import FdoPinError
from fdo_pin.model.disturbances import Friction, SquareWave, Step
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.plant import (
    NEWTON_TOLERANCE,
    ExternalTable,
    FrictionSolveFailed,
    Mismatch,
    PinocchioPlant,
    explicit_substeps,
    imex_substeps,
    implicit_friction,
    integration,
    prepare_run,
    reversal_substeps,
)
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.sensors import SensorNoise


def _energy(robot, q, v):
    data = robot.model.createData()
    mass_matrix = pin.crba(robot.model, data, q)
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    return 0.5 * v @ mass_matrix @ v + pin.computePotentialEnergy(robot.model, data, q)


def test_rk4_conserves_energy_without_friction_or_torque():
    robot = load_robot("ur5")
    plant = PinocchioPlant(robot, substeps=2, scheme="explicit", dt=1e-3)
    q, v = np.array([0.3, -1.0, 1.2, 0.1, 0.4, 0.0]), np.zeros(6)
    start = _energy(robot, q, v)
    for k in range(1000):
        q, v, _ = plant.advance(q, v, np.zeros(6), k * 1e-3)
    assert abs(_energy(robot, q, v) - start) < 1e-6 * max(1.0, abs(start))
    assert np.abs(v).max() > 0.5  # it did move


def test_implicit_friction_solves_the_backward_euler_equation_from_far_away():
    mass_matrix = np.array([[2e-3, 5e-4], [5e-4, 1e-3]])  # light links: μ_c h / (v_s M) ≈ 10³
    friction = Friction(np.array([0.5, 0.2]), np.array([2.0, 1.0]))
    h = 1e-3
    for v in (np.array([3.0, -0.02]), np.array([0.03, 0.03]), np.array([-50.0, 40.0])):
        x = implicit_friction(mass_matrix, v, h, friction)
        residual = mass_matrix @ (x - v) + h * friction.torque(x)
        assert np.abs(residual).max() < 1e-14
    # one joint by hand: m (x − v) + h (η x + μ tanh(x / v_s)) = 0 at x = 0 exactly when v = 0
    assert implicit_friction(np.eye(1), np.zeros(1), h, Friction(np.ones(1), np.ones(1)))[0] == 0.0


def test_implicit_friction_converges_where_a_heavy_mode_couples_a_light_one(monkeypatch):
    """M = R diag(1, 10⁻⁴) Rᵀ, R a 45° rotation (cond 10⁴, a heavy mode and a light one sharing both
    joints), moving along the light mode with v_s = 1 mm/s: each Newton step crosses a saturated tanh
    into stiction and its line search cuts it to nothing, so the solve takes majorized steps. F is strongly monotone with modulus λ_min(M), so
    ``‖x − x*‖ ≤ ‖F(x)‖ / λ_min(M)`` bounds the error whatever the method: below a thousandth of the
    step tolerance (the solve may end on a chord step). Velocities of 10⁹ rad/s converge too (the step
    tolerance is relative to ‖v‖∞ there, above rounding)."""
    from fdo_pin.sim import plant

    rotation = np.sqrt(0.5) * np.array([[1.0, -1.0], [1.0, 1.0]])
    mass_matrix = rotation @ np.diag([1.0, 1e-4]) @ rotation.T
    friction = Friction(np.zeros(2), np.ones(2), 1e-3)
    original, majorized = plant._majorized_step, []

    def counted(*args):
        majorized.append(args)
        return original(*args)

    monkeypatch.setattr(plant, "_majorized_step", counted)
    for v, h in ((np.array([1.0, -1.0]), 5e-4), (np.array([1.0, -0.9]), 1e-4), (np.array([3e9, 1e9]), 1e-3)):
        x = implicit_friction(mass_matrix, v, h, friction)
        residual = mass_matrix @ (x - v) + h * friction.torque(x)
        assert np.linalg.norm(residual) / 1e-4 <= 1e-3 * NEWTON_TOLERANCE * max(1.0, np.abs(v).max()), (v, x)
    assert majorized  # the edge was reached
    assert np.abs(implicit_friction(mass_matrix, np.array([1.0, -1.0]), 5e-4, friction)).max() < 3e-4  # nearly stuck


def test_external_table_sums_steps_and_square_waves():
    step = Step(np.array([5.0, 0.0]), start=0.3, duration=0.5)
    wave = SquareWave(np.array([0.0, 2.0]), period=0.4, duty=0.5, start=0.1)
    edges = sorted(step.edges(1.0) + wave.edges(1.0))
    table = ExternalTable.from_scenario((step, wave), 2, edges, 1.0)
    for t in (0.0, 0.15, 0.29, 0.31, 0.45, 0.6, 0.79, 0.81, 0.95):  # between edges (at an edge: rounding)
        assert np.array_equal(table.at(t), step.torque(t) + wave.torque(t)), t


def test_mismatch_changes_the_true_model_only():
    nominal = load_robot(PAPER_URDF)
    true = Mismatch(last_link_mass_scale=1.2, payload_kg=0.5, armature_scale=2.0).apply(nominal)
    assert np.isclose(true.model.inertias[2].mass, 1.5 * 1.2 + 0.5)
    assert np.allclose(true.armature, [10.0, 10.0])
    assert nominal.model.inertias[2].mass == 1.5 and nominal.armature.tolist() == [5.0, 5.0]
    parameters = Mismatch(last_link_mass_scale=1.2, payload_kg=0.5, mass_scale=0.9, armature_scale=2.0).parameters(2)
    assert np.allclose(parameters, [0.9, 0.9 * 1.2, 0.5, 2.0, 2.0])


def _panda_with_light_friction():
    """Panda, friction η = 0.1, μ = 5 on every joint (some sticking modes slaved at 1 ms, some not), a
    configuration q and ``(M⁻¹)_ii`` there by hand."""
    robot = load_robot("panda")
    q = np.array([0, 0, 0, -1.5, 0, 1.5, 0.0])
    mass_matrix = pin.crba(robot.model, robot.model.createData(), q)
    inverse = np.diag(np.linalg.inv(np.triu(mass_matrix) + np.triu(mass_matrix, 1).T))
    return robot, Friction(np.full(7, 0.1), np.full(7, 5.0)), q, inverse


def test_substep_rules_follow_the_friction_stiffness():
    robot, light, q, inverse = _panda_with_light_friction()
    rates = light.stiffness() * inverse * 1e-3  # λ_i dt
    explicit = explicit_substeps(robot, light, q, 1e-3)
    assert rates.max() / explicit <= 0.25 < rates.max() / (explicit - 1)
    resolved = rates[rates < 30.0]  # the others are slaved at the control period
    assert 0 < resolved.size < rates.size
    assert imex_substeps(robot, light, q, 1e-3) == math.ceil(resolved.max())
    # a slipping joint's viscous mode is resolved too, even where its sticking mode is slaved
    sticky = Friction(np.full(7, 100.0), np.full(7, 1000.0))
    slipping = sticky.viscous * inverse * 1e-3
    assert np.all(sticky.stiffness() * inverse * 1e-3 >= 30.0) and slipping.max() < 30.0
    assert imex_substeps(robot, sticky, q, 1e-3) == math.ceil(slipping.max()) > 1  # sticking alone: 1
    assert integration(robot, light, q[None], 1e-3) == ("imex", imex_substeps(robot, light, q, 1e-3))
    assert integration(robot, None, q[None], 1e-3) == ("explicit", 1)


def test_a_period_where_a_joint_reverses_takes_the_friction_slope_at_its_slowest_speed():
    robot, light, q, inverse = _panda_with_light_friction()
    floor = imex_substeps(robot, light, q, 1e-3)
    rule = reversal_substeps(robot, light, q, 1e-3, floor)
    slaved = light.stiffness() * inverse * 1e-3 >= 30.0
    assert 0 < slaved.sum() < 7 and np.all(rule.viscous[slaved] == 0) and np.all(rule.coulomb[slaved] == 0)
    joint = int(np.argmax(np.where(slaved, 0.0, inverse)))  # the fastest resolved mode
    v_s, m = light.smoothing_velocity, inverse[joint] * 1e-3 / 0.25  # λ h ≤ 0.25 ⇒ ceil(λ dt / 0.25)
    far = np.full(7, 100 * v_s)
    assert rule.count(far, far) == floor  # slipping everywhere: the run's substeps
    crossing, before = far.copy(), far.copy()
    crossing[joint], before[joint] = 0.5 * v_s, 2.0 * v_s  # 2·0.5 − 2 = −1: it reverses within the period
    sticking = math.ceil((0.1 + 5.0 / v_s) * m)
    assert sticking > floor and rule.count(crossing, before) == sticking
    crossing[joint], before[joint] = 1.0 * v_s, 1.5 * v_s  # slowest ahead: 0.5 v_s, sech² bound 1/(1 + 0.5²)
    slowing = math.ceil((0.1 + 5.0 / v_s / 1.25) * m)
    assert floor < slowing < sticking and rule.count(crossing, before) == slowing
    crossing[joint] = np.nan  # no count from a NaN (the friction solve stops that run)
    stuck = far.copy()
    stuck[int(np.flatnonzero(slaved)[0])] = 0.0  # a slaved mode at rest sets no count either
    assert rule.count(crossing, far) == floor == rule.count(stuck, stuck)
    assert reversal_substeps(robot, None, q, 1e-3, 1) is None


def test_the_reversal_rule_slaves_a_mode_where_imex_substeps_does_and_counts_a_rotor_by_its_inertia(write_urdf):
    """One link, M = 0.01 kg·m²: ``(η + μ/v_s) dt / M = 30`` exactly is slaved (no count); a resolved
    mode's coefficients are ``μ/v_s · (1/M) · dt/0.25``, with ``1/B`` in place of ``1/M`` where a
    flexible joint's friction acts on its rotor."""
    from conftest import joint, link, robot_xml

    from fdo_pin.model.hardware import parse_hardware
    from fdo_pin.sim.drive import resolve

    robot = load_robot(write_urdf(robot_xml(joint("j", "base", "l1"), link("l1", com="0 0 0")), "one"))
    q, dt = np.zeros((1, 1)), 1e-3
    at_the_limit = Friction(np.array([0.0]), np.array([3.0]))
    assert at_the_limit.stiffness()[0] * (1 / 0.01) * dt == 30.0
    slaved = reversal_substeps(robot, at_the_limit, q, dt, 1)
    assert slaved.viscous[0] == slaved.coulomb[0] == 0.0 and imex_substeps(robot, at_the_limit, q, dt) == 1
    friction = Friction(np.array([0.5]), np.array([1.0]))
    link_side = reversal_substeps(robot, friction, q, dt, 1)
    assert link_side.coulomb[0] == pytest.approx(1.0 / 0.01 / 0.01 * dt / 0.25, rel=1e-12)  # 40
    assert link_side.viscous[0] == pytest.approx(0.5 / 0.01 * dt / 0.25, rel=1e-12)
    drive = resolve(parse_hardware({"joint_stiffness": 1.0, "rotor_inertia": 0.03}, "t"), robot, dt, 10, 0)
    rotor_side = reversal_substeps(robot, friction, q, dt, 1, drive)
    assert rotor_side.coulomb[0] == pytest.approx(1.0 / 0.01 / 0.03 * dt / 0.25, rel=1e-12)


def test_sensor_noise_is_drawn_per_sample_q_then_v_from_its_seed():
    robot = load_robot(PAPER_URDF)
    scenario = replace(make_scenario(robot, "paper"), duration=0.05, noise=SensorNoise(3e-6, 7e-4, seed=4))
    noise = prepare_run(robot, scenario).noise
    rng = np.random.default_rng(4)
    expected = np.array([[rng.normal(0.0, 3e-6, 2), rng.normal(0.0, 7e-4, 2)] for _ in range(scenario.steps + 1)])
    assert np.array_equal(noise, expected)


def test_implicit_friction_gives_up_at_once_on_a_non_finite_velocity():
    """A NaN can never converge: the solve says so (the run stops on the friction fault) instead of
    iterating 60 Newton steps of NaN; the C loop returns its friction fault the same way."""
    friction = Friction(np.array([0.5]), np.array([2.0]))
    with pytest.raises(FrictionSolveFailed):
        implicit_friction(np.eye(1), np.array([np.nan]), 1e-3, friction)


def test_an_unknown_friction_scheme_is_refused_naming_it():
    robot = load_robot(PAPER_URDF)
    with pytest.raises(FdoPinError, match="friction_scheme: 'split' is not one of imex, explicit, auto"):
        integration(robot, None, np.zeros((1, 2)), 1e-3, "split")
    assert integration(robot, None, np.zeros((1, 2)), 1e-3, "explicit") == ("explicit", 1)


def test_the_substep_rules_resolve_a_flexible_joints_spring_mode(write_urdf):
    """One link (M = 0.01 kg·m² about its axis), a rotor B = 0.03 on a spring K: the spring mode
    ω = √(K (1/B + 1/M)) sets h ω ≤ 0.25 under RK4 and ≤ 0.1 under IMEX; the rotor's friction
    (η + μ/v_s)/B joins the friction rules in place of 1/M; an overdamped spring sets D (1/B + 1/M)."""
    from conftest import joint, link, robot_xml

    from fdo_pin.model.hardware import parse_hardware
    from fdo_pin.sim.drive import resolve

    robot = load_robot(write_urdf(robot_xml(joint("j", "base", "l1"), link("l1", com="0 0 0")), "one"))
    q, dt = np.zeros((1, 1)), 1e-3
    compliance = 1 / 0.03 + 1 / 0.01
    for table, rate in (({"joint_stiffness": 4e4, "rotor_inertia": 0.03}, math.sqrt(4e4 * compliance)),
                        ({"joint_stiffness": 1.0, "joint_damping": 30.0, "rotor_inertia": 0.03}, 30.0 * compliance)):
        drive = resolve(parse_hardware(table, "t"), robot, dt, 10, 0)
        assert explicit_substeps(robot, None, q, dt, drive) == math.ceil(rate * dt / 0.25)
        assert imex_substeps(robot, None, q, dt, drive) == math.ceil(rate * dt / 0.1)
    drive = resolve(parse_hardware({"joint_stiffness": 1.0, "rotor_inertia": 0.003}, "t"), robot, dt, 10, 0)
    friction = Friction(np.array([6.0]), np.array([1.0]))  # sticking (η + μ/v_s)/B dt = 35: slaved; slipping η/B dt = 2
    assert explicit_substeps(robot, friction, q, dt, drive) == math.ceil(106.0 / 0.003 * dt / 0.25) == 142
    assert imex_substeps(robot, friction, q, dt, drive) == 2
    rigid = explicit_substeps(robot, friction, q, dt)  # the same friction on the 0.01 kg·m² link instead
    assert rigid == math.ceil(106.0 / 0.01 * dt / 0.25)


def test_the_friction_potential_by_hand():
    """Φ(x) = ½(x − v)ᵀM(x − v) + h Σ(½η x² + μ v_s log cosh(x/v_s)), log cosh by math.cosh where it is
    finite and |y| − log 2 where cosh overflows (e^{−2|y|} = 0 there)."""
    from fdo_pin.sim.plant import friction_potential

    mass_matrix, v, h = np.array([[2.0, 0.5], [0.5, 1.0]]), np.array([1.0, -2.0]), 1e-3
    friction = Friction(np.array([0.5, 0.2]), np.array([2.0, 1.0]), 0.01)
    for x, log_cosh in ((np.array([0.3, -0.004]), [math.log(math.cosh(30.0)), math.log(math.cosh(-0.4))]),
                        (np.array([-100.0, 0.0]), [1e4 - math.log(2.0), 0.0])):
        e = x - v
        by_hand = 0.5 * (2.0 * e[0] ** 2 + 2 * 0.5 * e[0] * e[1] + 1.0 * e[1] ** 2) + h * (
            0.5 * 0.5 * x[0] ** 2 + 0.5 * 0.2 * x[1] ** 2 + 2.0 * 0.01 * log_cosh[0] + 1.0 * 0.01 * log_cosh[1])
        assert friction_potential(mass_matrix, v, x, h, friction) == pytest.approx(by_hand, rel=1e-14)


def test_the_majorized_step_minimises_the_majorizer_and_stretches_it_six_times_at_most():
    """From x, weights w_i = η_i + μ_i tanh(x_i/v_s)/x_i (η_i + μ_i/v_s at a stuck joint, x_i = 0), the
    majorizer's minimiser m = (M + h diag(w))⁻¹ M v by hand; then x + 2^k (m − x) while Φ falls. One joint
    nearly stuck (x = 10⁻⁶, v = 1, v_s = 10⁻⁵): m = 1/(1 + h w) ≈ 0.0099 and Φ ≈ ½(1 − t)² + h|t| falls
    past t = 64 m, so the step stops at the 6th stretch. At v = x = 0 nothing lowers Φ: (x, False)."""
    from fdo_pin.sim.plant import _majorized_step, friction_potential

    h = 1e-3
    one = Friction(np.zeros(1), np.ones(1), 1e-5)
    x, v = np.array([1e-6]), np.array([1.0])
    weight = 1.0 / 1e-5 * math.tanh(0.1) / 0.1
    minimiser = 1.0 / (1.0 + h * weight)
    point, lowered = _majorized_step(np.eye(1), v, x, h, one)
    assert lowered and point[0] == pytest.approx(1e-6 + 64 * (minimiser - 1e-6), rel=1e-13)
    beyond = 1e-6 + 128 * (minimiser - 1e-6)  # Φ still falls there: the stretch is capped, not stopped
    assert friction_potential(np.eye(1), v, np.array([beyond]), h, one) < friction_potential(np.eye(1), v, point, h, one)

    mass_matrix, v = np.array([[2.0, 0.5], [0.5, 1.0]]), np.array([0.3, 0.8])
    friction = Friction(np.array([0.5, 0.2]), np.array([2.0, 1.0]), 0.01)
    x = np.array([0.0, 0.5])  # joint 1 stuck, joint 2 slipping: tanh(50)/0.5
    weights = np.array([0.5 + 2.0 / 0.01, 0.2 + 1.0 * math.tanh(50.0) / 0.5])
    minimiser = np.linalg.solve(mass_matrix + h * np.diag(weights), mass_matrix @ v)
    point, lowered = _majorized_step(mass_matrix, v, x, h, friction)
    stretch = (point - x) / (minimiser - x)
    assert lowered and np.allclose(stretch, stretch[0], rtol=1e-9)
    assert np.isclose(stretch[0], 2.0 ** np.arange(7), rtol=1e-9).any()  # a doubling of the step, rounded
    assert friction_potential(mass_matrix, v, point, h, friction) <= friction_potential(mass_matrix, v, minimiser, h,
                                                                                         friction)
    still, lowered = _majorized_step(mass_matrix, np.zeros(2), np.zeros(2), h, friction)
    assert not lowered and np.array_equal(still, np.zeros(2))


def test_the_stick_slip_start_is_the_solution_on_a_diagonal_mass_matrix_one_newton_step_even_at_2e6_rad_s(
        monkeypatch):
    """Joints slipping far beyond v_s (tanh = 1 in floating point) on a diagonal M: the start
    x_i = sgn(v_i)(|v_i| − hμ_i/M_ii)/(1 + hη_i/M_ii) solves M(x − v) + h(ηx + μ sgn x) = 0, so one
    Newton step, below the tolerance 10⁻⁸ · max(1, ‖v‖∞) (2·10⁻² rad/s here: the rounding of a
    2·10⁶ rad/s joint is far above 10⁻⁸), ends the solve."""
    solves = []
    solve = np.linalg.solve
    monkeypatch.setattr(np.linalg, "solve", lambda a, b: solves.append(1) or solve(a, b))
    mass_matrix, v, h = np.diag([1.0, 2.0]), np.array([0.6, -2e6]), 1e-3
    friction = Friction(np.array([10.0, 4.0]), np.array([100.0, 50.0]), 1e-3)
    x = implicit_friction(mass_matrix, v, h, friction)
    assert len(solves) == 1
    assert x == pytest.approx([(0.6 - 0.1) / 1.01, -(2e6 - 0.025) / 1.002], rel=1e-15)


def test_implicit_friction_says_why_it_gives_up_on_a_non_finite_mass_matrix():
    with pytest.raises(FrictionSolveFailed, match="^implicit friction step did not converge$"):
        implicit_friction(np.array([[np.nan]]), np.array([1.0]), 1e-3, Friction(np.array([0.5]), np.array([2.0])))


def test_after_a_full_newton_step_below_v_s_the_solve_ends_on_a_chord_step_with_that_steps_jacobian(monkeypatch):
    """From the stick–slip start of v = (4, −2) mm/s (v_s = 10 mm/s), one full Newton step, then the chord
    step with the same Jacobian is below the tolerance and ends the solve: two solves, one matrix. The end
    is within 10⁻³ tolerances of the root that Newton steps from it reach (the chord's error: the
    Jacobian's change times the chord step)."""
    matrices, solve = [], np.linalg.solve
    monkeypatch.setattr(np.linalg, "solve", lambda a, b: matrices.append(a.copy()) or solve(a, b))
    mass_matrix, v, h = np.array([[2e-3, 5e-4], [5e-4, 1e-3]]), np.array([0.004, -0.002]), 1e-3
    friction = Friction(np.array([0.5, 0.2]), np.array([2.0, 1.0]))
    x = implicit_friction(mass_matrix, v, h, friction)
    assert len(matrices) == 2 and np.array_equal(matrices[0], matrices[1])
    root = x.copy()
    for _ in range(3):
        slope = np.tanh(root / friction.smoothing_velocity)
        jacobian = mass_matrix + np.diag(h * (friction.viscous + friction.coulomb / friction.smoothing_velocity
                                              * (1.0 - slope**2)))
        root = root - solve(jacobian, mass_matrix @ (root - v) + h * friction.torque(root))
    assert np.abs(x - root).max() < 1e-3 * NEWTON_TOLERANCE
