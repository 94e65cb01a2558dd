"""Default-gain design points: the operating range, the inertia scale, the acceleration authority."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from conftest import PAPER_URDF

from fdo_pin.control.design import design_point, full_range, operating_range
from fdo_pin.errors import FdoPinError, FdoPinWarning
from fdo_pin.model.robot import load_robot


def test_the_paper_arm_inertia_scale_matches_its_closed_form_mass_matrix():
    # m22 = m2 l2² + J2 is constant; m11 = (m1+m2) l1² + m2 l2² + 2 m2 l1 l2 cos q2 + J1 has median
    # 7.96 kg·m² over q2 uniform in ±π (the median of cos of a uniform angle is 0), docs/method.md §1;
    # the median of 64 samples of 2.4 cos q2 has a standard error of 2.4·π/(2·8) ≈ 0.47 kg·m²
    design = design_point(load_robot(PAPER_URDF), 1e-3)
    assert design.inertia_scale[1] == pytest.approx(1.5 * 0.8**2 + 5.0, rel=1e-12)
    assert design.inertia_scale[0] == pytest.approx(2.0 + 0.96 + 5.0, abs=1.0)


def test_acceleration_authority_bounds_what_every_actuator_together_can_do():
    robot = load_robot(PAPER_URDF)
    design = design_point(robot, 1e-3)
    # at any q, |M⁻¹ τ|_i ≤ Σ_j |M⁻¹_ij| τ_j ≤ authority_i: check on fresh configurations
    rng = np.random.default_rng(3)
    import pinocchio as pin

    for _ in range(20):
        q = robot.sample_configuration(rng)
        mass_matrix = pin.crba(robot.model, robot.model.createData(), q)
        mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
        reachable = np.abs(np.linalg.inv(mass_matrix)) @ robot.effort_limit
        assert np.all(reachable <= design.acceleration_authority * 1.05)


def test_the_full_range_uses_limits_and_keeps_speeds_within_pi_and_two_pi():
    robot = load_robot("finger_edu")  # declares 1000 rad/s
    where = full_range(robot)
    assert np.allclose(where.velocity_max, 2 * math.pi)
    assert np.allclose(full_range(load_robot("so100")).velocity_max, math.pi)  # declares 1 rad/s
    assert np.allclose(full_range(load_robot("ur5")).velocity_max, [3.15] * 3 + [3.2] * 3)
    assert np.allclose(where.position_lower, robot.position_lower)
    unbounded = full_range(load_robot("double_pendulum"))
    assert np.allclose(unbounded.position_lower, -math.pi) and np.allclose(unbounded.position_upper, math.pi)


def test_a_narrower_operating_range_narrows_the_fuzzy_sets():
    robot = load_robot("ur5")
    where = operating_range(robot, {"position_lower": -1.0, "position_upper": 1.0, "velocity_max": 0.5}, "cfg")
    design = design_point(robot, 1e-3, where)
    assert np.allclose(design.position_low, -1.0) and np.allclose(design.speed_max, 0.5)
    assert not np.allclose(design.inertia_scale, design_point(robot, 1e-3).inertia_scale)


@pytest.mark.parametrize(
    "table, message",
    [
        ({"position_lower": -10.0}, "positions must lie within the joint limits"),
        ({"position_lower": 1.0, "position_upper": 0.5}, "needs position_lower < position_upper on every joint"),
        ({"position_lower": 0.5, "position_upper": 0.5}, "needs position_lower < position_upper on every joint"),
        ({"velocity_max": 0.0}, "velocity_max must be positive"),
        ({"velocity_max": [1.0, 2.0]}, "velocity_max needs 1 or 6 numbers"),
        ({"velocity_max": "fast"}, "velocity_max needs 1 or 6 numbers, got 'fast'"),
        ({"velocity_max": float("nan")}, "velocity_max must be finite"),
        ({"speed": 1.0}, r"unknown key\(s\) \['speed'\]"),
    ],
)
def test_a_bad_operating_range_is_refused_in_one_line_naming_the_config(table, message):
    with pytest.raises(FdoPinError, match=f"^cfg.toml: \\[operating_range\\] {message}"):
        operating_range(load_robot("ur5"), table, "cfg.toml")


def test_the_operating_range_may_reach_the_joint_limits_exactly_and_not_a_micro_radian_beyond():
    robot = load_robot("ur5")
    lower, upper = robot.position_range()
    where = operating_range(robot, {"position_lower": lower.tolist(), "position_upper": upper.tolist()}, "cfg")
    assert np.array_equal(where.position_lower, lower) and np.array_equal(where.position_upper, upper)
    rounding = {"position_lower": lower - 1e-12, "position_upper": upper + 1e-12}  # a limit up to rounding: accepted
    for key, limit in rounding.items():
        assert np.array_equal(getattr(operating_range(robot, {key: limit.tolist()}, "cfg"), key), limit)
    for key, beyond in (("position_lower", lower - 1e-6), ("position_upper", upper + 1e-6),
                        ("position_lower", np.nextafter(rounding["position_lower"], -np.inf)),
                        ("position_upper", np.nextafter(rounding["position_upper"], np.inf))):
        with pytest.raises(FdoPinError, match=r"^cfg: \[operating_range\] positions must lie within the joint limits"):
            operating_range(robot, {key: beyond.tolist()}, "cfg")


def _authority_by_hand(robot, effort_nm, samples=400):
    import pinocchio as pin

    rng, data, largest = np.random.default_rng(7), robot.model.createData(), np.zeros(robot.dof)
    lower, upper = robot.position_range()
    for _ in range(samples):
        mass_matrix = pin.crba(robot.model, data, rng.uniform(lower, upper))
        mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
        largest = np.maximum(largest, np.abs(np.linalg.inv(mass_matrix)) @ effort_nm)
    return largest


def test_the_authority_of_each_joint_is_its_own_and_unlimited_joints_count_1000_nm():
    """Per joint (not the largest of all), from the effort limits: UR5's authority is within −30 %
    … +10 % of the largest Σ_j |M0⁻¹_ij| τ_max,j over 400 other samples (64 in the design point), and its
    wrist's is 3× its shoulder's (2476 vs 739 rad/s²). A joint without an effort limit counts as
    1000 N·m (double_pendulum declares effort 0)."""
    robot = load_robot("ur5")
    authority, by_hand = design_point(robot, 1e-3).acceleration_authority, _authority_by_hand(robot, robot.effort_limit)
    assert np.all(authority <= 1.1 * by_hand) and np.all(authority >= 0.7 * by_hand)
    assert authority[5] > 3 * authority[1]
    pendulum = load_robot("double_pendulum")
    authority, by_hand = design_point(pendulum, 1e-3).acceleration_authority, _authority_by_hand(pendulum, np.full(2, 1e3))
    assert np.all(authority <= 1.1 * by_hand) and np.all(authority >= 0.7 * by_hand)


# --- gains designed for the drive -------------------------------------------------------------------------------

from fdo_pin.control.design import (  # noqa: E402
    CROSSOVER_PER_BANDWIDTH,
    PHASE_MARGIN_DEG,
    PHASE_MARGIN_IDEAL_RAD,
    command_delay,
    delay_margin,
    drive_lag,
)
from fdo_pin.model.hardware import Hardware  # noqa: E402


def test_the_critically_damped_loop_crosses_over_at_2_06_omega_with_76_degrees_of_margin():
    # |ω² + 2jωω_x| = ω_x² by hand: (ω_x/ω)⁴ − 4 (ω_x/ω)² − 1 = 0, phase margin atan(2 ω_x/ω)
    ratio = CROSSOVER_PER_BANDWIDTH
    assert abs(complex(1.0, 2 * ratio)) == pytest.approx(ratio**2, rel=1e-14)
    assert math.degrees(PHASE_MARGIN_IDEAL_RAD) == pytest.approx(76.345, abs=1e-3)


def test_the_ideal_drive_keeps_the_sample_rate_design_bit_for_bit():
    robot = load_robot("ur5")
    ideal = design_point(robot, 1e-3)
    by_hand = np.minimum(0.3 / 1e-3, np.sqrt(0.5 * robot.effort_limit / (ideal.inertia_scale * 3e-3)))
    assert np.array_equal(ideal.bandwidth, by_hand)
    assert ideal.observer_period == 1e-3 and ideal.drive == {}
    assert command_delay(robot, 1e-3, Hardware()) == 0


def test_a_pure_latency_gives_the_closed_form_bandwidth_and_delay_margin():
    """With a latency L and nothing else, the drive takes ω_x (h/2 + L) at crossover: the bandwidth
    solves ω_x T = φ₀ − 45° in closed form, and the delay margin left is then zero."""
    with pytest.warns(FdoPinWarning):
        robot = load_robot("double_pendulum")  # no effort limit: the torque bound is infinite
    h, latency = 1e-3, 2e-3
    hardware = Hardware(latency_s=latency)
    design = design_point(robot, h, hardware=hardware)
    budget = PHASE_MARGIN_IDEAL_RAD - math.radians(PHASE_MARGIN_DEG)
    closed_form = budget / (CROSSOVER_PER_BANDWIDTH * (h / 2 + latency))
    assert design.bandwidth == pytest.approx([closed_form] * 2, rel=1e-12)
    lag = drive_lag(robot, h, hardware, design.inertia_scale)
    assert delay_margin(design, lag) == pytest.approx([math.radians(PHASE_MARGIN_DEG) / (CROSSOVER_PER_BANDWIDTH
                                                                                        * closed_form)] * 2, rel=1e-9)
    # the ideal design's margin at the same arm, by hand: (φ₀ − ω_x h/2) / ω_x at ω_c = 0.3/h
    ideal = design_point(robot, h)
    crossover = CROSSOVER_PER_BANDWIDTH * 300.0
    assert delay_margin(ideal) == pytest.approx([(PHASE_MARGIN_IDEAL_RAD - crossover * h / 2) / crossover] * 2,
                                                rel=1e-12)


def test_the_drive_lag_adds_each_part_by_hand():
    robot = load_robot(PAPER_URDF)
    h = 1e-3
    hardware = Hardware(latency_s=1.5e-3, feedback_period_s=2e-3, velocity="difference", encoder_bits=12,
                        velocity_filter_hz=100.0, actuator_bandwidth_hz=250.0)
    lag = drive_lag(robot, h, hardware, np.array([2.0, 0.5]))
    # T = h/2 + L + (m − 1) h/2 + m h/2 with m = 2
    assert lag.delay_s == pytest.approx(0.5e-3 + 1.5e-3 + 0.5e-3 + 1e-3, rel=1e-14)
    assert lag.velocity_filter_rad_s == pytest.approx(200 * math.pi) and lag.current_loop_rad_s == pytest.approx(500 * math.pi)
    gain = 1 - math.exp(-200 * math.pi * 2e-3)  # one count over the 2 ms refresh, through the filter
    assert lag.count_rad_s == pytest.approx([2 * math.pi / 4096 / 2e-3 * gain] * 2, rel=1e-12)
    omega = 300.0
    assert lag.phase(omega) == pytest.approx(omega * 3.5e-3 + math.atan(omega / (200 * math.pi))
                                             + math.atan(omega / (500 * math.pi)), rel=1e-14)
    # the observer: T_o = T + 1/ω_v + 1/ω_a, h_o = T_o / 2, d = round((T_o − h/2) / h)
    effect = 3.5e-3 + 1 / (200 * math.pi) + 1 / (500 * math.pi)
    assert lag.observer_period(h) == pytest.approx(effect / 2, rel=1e-14)
    assert command_delay(robot, h, hardware) == round((effect - h / 2) / h) == 5


def test_the_drive_lag_below_1_hz_with_a_declared_rotor_and_the_observer_period_by_hand():
    """Filters and current loops below 1 Hz count; a declared rotor inertia replaces the armature, a zero one leaves
    the joint rigid (no mode); the observer period is the largest of h, T_o/2 and 0.5/(ω_mode/3); d rounds
    (T_o − h/2)/h."""
    robot = load_robot(PAPER_URDF)
    h, inertia = 1e-3, np.array([2.0, 0.5])
    slow = drive_lag(robot, h, Hardware(velocity_filter_hz=0.5, actuator_bandwidth_hz=0.25), inertia)
    assert slow.velocity_filter_rad_s == pytest.approx(math.pi) and slow.current_loop_rad_s == pytest.approx(0.5 * math.pi)
    soft = drive_lag(robot, h, Hardware(joint_stiffness=[2e4, 8e3], rotor_inertia=[0.5, 0.0]), inertia)
    assert soft.joint_mode_rad_s[0] == pytest.approx(100.0, rel=1e-14) and soft.joint_mode_rad_s[1] == math.inf
    stiff = drive_lag(robot, h, Hardware(joint_stiffness=2e4, rotor_inertia=0.75), inertia)
    assert stiff.joint_mode_rad_s == pytest.approx([100.0, 200.0], rel=1e-14)  # (K/M0_ii)^½, rotor given, not armature
    assert soft.observer_period(h) == pytest.approx(0.5 / (100.0 / 3), rel=1e-14)  # the mode's: 15 ms
    rigid = drive_lag(robot, h, Hardware(latency_s=1e-4), inertia)
    assert rigid.observer_period(h) == h  # T_o/2 = 0.3 ms: never below the control period
    assert command_delay(robot, h, Hardware(latency_s=1.4e-3)) == round((1.9e-3 - h / 2) / h) == 1


def test_a_coarse_encoder_and_a_soft_joint_bound_the_bandwidth():
    robot = load_robot(PAPER_URDF)
    coarse = Hardware(encoder_bits=10, velocity="difference")
    design = design_point(robot, 1e-3, hardware=coarse)
    count = 2 * math.pi / 1024 / 1e-3  # rad/s of one count differenced over 1 ms, no filter
    by_count = 0.025 * 100.0 / (2 * design.inertia_scale * count)  # 2ω M0 · count = 2.5 % of 100 N·m
    assert design.bandwidth == pytest.approx(by_count, rel=1e-12)
    soft = Hardware(joint_stiffness=2e4)  # rotor inertia: the paper arm's 5 kg·m² armature
    design = design_point(robot, 1e-3, hardware=soft)
    mode = np.sqrt(2e4 / design.inertia_scale)  # the link on its spring against a held rotor
    assert design.bandwidth == pytest.approx(mode / 3, rel=1e-12)


def test_every_law_gets_the_same_bandwidth_on_the_same_drive():
    from fdo_pin.control.controllers import build_controller
    from fdo_pin.control.gains import controller_values

    robot = load_robot("ur5")
    hardware = Hardware(latency_s=1e-3, velocity="difference", encoder_bits=17, velocity_filter_hz=200.0)
    omega = design_point(robot, 1e-3, hardware=hardware).bandwidth
    values = {name: controller_values(robot, build_controller(robot, name), 1e-3, hardware=hardware)
              for name in ("fdo-ntsmc", "computed-torque", "pd")}
    assert np.allclose(values["computed-torque"]["natural_frequency"], omega, rtol=1e-15, atol=0)
    assert np.allclose(values["fdo-ntsmc"]["k"] * 2, omega**2, rtol=1e-12, atol=0)
    inertia = design_point(robot, 1e-3, hardware=hardware).inertia_scale
    assert np.allclose(values["pd"]["kp"], inertia * omega**2, rtol=1e-12, atol=0)
    assert np.all(omega < 0.3 / 1e-3)


def test_a_design_point_on_a_drive_carries_its_table_observer_period_and_command_delay():
    """The drive's keys as given, h_o = T_o/2 and d = round((T_o − h/2)/h) by hand (the drive of
    test_the_drive_lag_adds_each_part_by_hand), and no warning on a drive without an encoder bound."""
    robot, h = load_robot(PAPER_URDF), 1e-3
    hardware = Hardware(latency_s=1.5e-3, feedback_period_s=2e-3, velocity="difference", encoder_bits=12,
                        velocity_filter_hz=100.0, actuator_bandwidth_hz=250.0)
    design = design_point(robot, h, hardware=hardware)
    assert design.drive == {"latency_s": 1.5e-3, "feedback_period_s": 2e-3, "encoder_bits": 12, "velocity": "difference",
                            "velocity_filter_hz": 100.0, "actuator_bandwidth_hz": 250.0}
    effect = 3.5e-3 + 1 / (200 * math.pi) + 1 / (500 * math.pi)
    assert design.observer_period == pytest.approx(effect / 2, rel=1e-14) and design.command_delay == 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no count to divide by: the count bound is absent, not a division by zero
        late = design_point(robot, h, hardware=Hardware(latency_s=2e-3))
    assert late.drive == {"latency_s": 2e-3} and late.command_delay == round((2.5e-3 - h / 2) / h) == 2
    assert late.observer_period == 2.5e-3 / 2


def test_the_bandwidth_uses_the_phase_budget_to_the_last_bit_and_goes_below_1_rad_s():
    """ω_c is the largest double whose crossover phase ω_x (h/2 + L) stays within φ₀ − 45°: on the
    boundary exactly, one ulp above it beyond; a second of latency gives the closed form's 0.27 rad/s."""
    with pytest.warns(FdoPinWarning):
        robot = load_robot("double_pendulum")  # no effort limit: the phase alone bounds ω_c
    h, budget = 1e-3, PHASE_MARGIN_IDEAL_RAD - math.radians(PHASE_MARGIN_DEG)
    for latency in (2e-3, 1.25e-3):
        omega = design_point(robot, h, hardware=Hardware(latency_s=latency)).bandwidth
        phase = CROSSOVER_PER_BANDWIDTH * omega * (h / 2 + latency)
        above = CROSSOVER_PER_BANDWIDTH * np.nextafter(omega, np.inf) * (h / 2 + latency)
        assert np.all(phase == budget) and np.all(above > budget)
    slow = design_point(robot, h, hardware=Hardware(latency_s=1.0)).bandwidth
    assert slow == pytest.approx([budget / (CROSSOVER_PER_BANDWIDTH * (h / 2 + 1.0))] * 2, rel=1e-12)
    assert np.all(slow < 0.3)


def test_a_fine_encoder_still_bounds_the_bandwidth_below_1_rad_s_of_count():
    """14 bits differenced over 1 ms: a count of 2π/2¹⁴/1 ms = 0.38 rad/s, and ω_c = 2.5 % τ_max / (2 M0_ii · count)
    (0.4-0.6 rad/s on the paper arm, below its phase and torque bounds)."""
    robot = load_robot(PAPER_URDF)
    design = design_point(robot, 1e-3, hardware=Hardware(encoder_bits=14, velocity="difference"))
    count = 2 * math.pi / 2**14 / 1e-3
    assert count < 1
    assert design.bandwidth == pytest.approx(0.025 * 100.0 / (2 * design.inertia_scale * count), rel=1e-12)


def test_the_ideal_drive_is_bounded_by_0_3_over_h_to_the_bit_at_10_khz_and_1024_hz():
    """0.3/h itself, not the double below it that a bisection capped there ends on (0.3/10⁻⁴ has an odd
    last bit); the ideal drive's observer period is h and it delays no command."""
    with pytest.warns(FdoPinWarning):
        robot = load_robot("double_pendulum")  # no effort limit: the sample-rate bound alone
    for h in (1e-4, 1 / 1024):
        design = design_point(robot, h)
        assert np.array_equal(design.bandwidth, [0.3 / h] * 2)
        assert design.observer_period == h and design.command_delay == 0 and design.drive == {}
