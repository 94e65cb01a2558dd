"""The drive between controller and joints: each effect against a hand computation, the [hardware]
table's edge, and the ideal drive leaving a run bit for bit as it was."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import PAPER_URDF

from fdo_pin.errors import FdoPinError
from fdo_pin.model.hardware import Hardware, parse_hardware
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.drive import Drive, resolve
from fdo_pin.sim.scenarios import make_scenario

DT = 1e-3


def _drive(v0=(0.0, 0.0), seed: int = 0, **keys) -> Drive:
    robot = load_robot(PAPER_URDF)
    inputs = resolve(parse_hardware(keys, "test"), robot, DT, 100, seed)
    return Drive(inputs, DT, np.zeros(len(v0)), np.array(v0, dtype=float))


def test_a_whole_period_of_latency_delivers_the_previous_command_and_zero_before_the_first():
    drive = _drive(latency_s=DT)
    first = drive.substep_torques(0, np.array([1.0, 2.0]), 4)
    second = drive.substep_torques(1, np.array([3.0, 4.0]), 4)
    assert np.array_equal(first, np.zeros((4, 2)))
    assert np.array_equal(second, np.tile([1.0, 2.0], (4, 1)))


def test_a_fraction_of_a_period_switches_part_way_through_it():
    drive = _drive(latency_s=0.3 * DT)  # the switch falls inside substep 1 (0.25–0.5 dt)
    drive.substep_torques(0, np.array([1.0, -1.0]), 4)
    out = drive.substep_torques(1, np.array([5.0, 3.0]), 4)
    # substep 0: the old command; substep 1: 0.05 dt old then 0.2 dt new, mean over 0.25 dt; then new
    assert out[0] == pytest.approx([1.0, -1.0], rel=1e-15)
    assert out[1] == pytest.approx([0.2 * 1.0 + 0.8 * 5.0, 0.2 * -1.0 + 0.8 * 3.0], rel=1e-12)
    assert np.array_equal(out[2:], np.tile([5.0, 3.0], (2, 1)))
    # the period's impulse is exact: 0.3 dt of the old command and 0.7 dt of the new
    assert out.mean(axis=0) == pytest.approx([0.3 * 1 + 0.7 * 5, 0.3 * -1 + 0.7 * 3], rel=1e-12)


def test_the_current_loop_is_an_exact_first_order_lag():
    bandwidth = 300.0
    drive = _drive(actuator_bandwidth_hz=bandwidth)
    rate, h = 2 * math.pi * bandwidth, DT / 2
    step = np.array([10.0, -4.0])
    means = np.vstack([drive.substep_torques(k, step, 2) for k in range(3)])  # 6 substeps of a unit step
    for j, mean in enumerate(means):  # mean of 1 − e^{−ωt} over [jh, (j+1)h], by hand
        exact = 1 - (math.exp(-rate * j * h) - math.exp(-rate * (j + 1) * h)) / (rate * h)
        assert mean == pytest.approx(step * exact, rel=1e-12)


def test_torque_noise_is_seeded_and_added_to_the_delivered_torque():
    a, b, c = (_drive(torque_noise=0.3, seed=s) for s in (7, 7, 8))
    tau = np.array([1.0, 1.0])
    first = a.substep_torques(0, tau, 4)
    assert np.array_equal(first, b.substep_torques(0, tau, 4))
    assert not np.array_equal(first, c.substep_torques(0, tau, 4))
    assert np.ptp(first, axis=0) == pytest.approx([0.0, 0.0], abs=0)  # one draw held over the period
    noise = np.array([_drive(torque_noise=0.3, seed=9).substep_torques(k, tau, 4)[0] for k in range(1)])
    assert noise.shape == (1, 2)
    many = resolve(parse_hardware({"torque_noise": 0.3}, "t"), load_robot(PAPER_URDF), DT, 20000, 3).torque_noise
    assert many.std() == pytest.approx(0.3, rel=0.03)


def test_the_encoder_counts_and_the_differenced_velocity_by_hand():
    bits = 12
    count = 2 * math.pi / 2**bits
    drive = _drive(encoder_bits=bits, velocity="difference", v0=(0.5, -0.5))
    q0 = np.array([0.1234567, -0.7654321])
    q_m, v_m = drive.measure(0, q0, np.zeros(2))
    assert np.array_equal(q_m, np.round(q0 / count) * count)
    assert np.array_equal(v_m, [0.5, -0.5])  # the first sample sees the initial velocity
    q1 = q0 + np.array([3e-3, -1e-3])
    q_m1, v_m1 = drive.measure(1, q1, np.array([99.0, 99.0]))  # the measured velocity is not used
    assert v_m1 == pytest.approx((np.round(q1 / count) - np.round(q0 / count)) * count / DT, rel=1e-12)
    assert np.array_equal(q_m1, np.round(q1 / count) * count)


def test_the_velocity_filter_and_the_feedback_period_hold():
    hz = 100.0
    drive = _drive(velocity_filter_hz=hz, feedback_period_s=2 * DT)
    gain = 1 - math.exp(-2 * math.pi * hz * 2 * DT)
    q = np.array([0.1, 0.2])
    _, v0 = drive.measure(0, q, np.array([1.0, 2.0]))
    held_q, held_v = drive.measure(1, q + 1.0, np.array([50.0, 50.0]))  # between refreshes: held
    assert np.array_equal(v0, [1.0, 2.0]) and np.array_equal(held_v, v0) and np.array_equal(held_q, q)
    _, v2 = drive.measure(2, q, np.array([3.0, 0.0]))
    assert v2 == pytest.approx([1.0 + gain * 2.0, 2.0 - gain * 2.0], rel=1e-12)


def test_a_prismatic_joint_takes_the_linear_encoder_count(tmp_path):
    from conftest import joint, link, robot_xml

    urdf = tmp_path / "slide.urdf"
    urdf.write_text(robot_xml(link("a"), link("b"), joint("j1", "base", "a"), joint("j2", "a", "b", kind="prismatic")))
    robot = load_robot(urdf)
    inputs = resolve(parse_hardware({"encoder_bits": 10, "encoder_resolution_m": 1e-5}, "t"), robot, DT, 10, 0)
    assert inputs.quantum == pytest.approx([2 * math.pi / 1024, 1e-5], rel=1e-15)


def test_the_ideal_drive_is_no_drive_and_a_run_with_an_empty_table_is_bit_identical():
    from fdo_pin.experiment import run

    robot = load_robot(PAPER_URDF)
    assert Hardware().ideal and parse_hardware({}, "t").ideal
    assert resolve(Hardware(), robot, DT, 10, 0) is None
    scenario = replace(make_scenario(robot, "paper"), duration=0.3)
    plain = run(robot, "fdo-ntsmc", scenario, plant="pinocchio")
    empty = run(robot, "fdo-ntsmc", replace(scenario, hardware=parse_hardware({}, "t")), plant="pinocchio")
    late = run(robot, "fdo-ntsmc", replace(scenario, hardware=parse_hardware({"latency_s": DT}, "t")),
               plant="pinocchio")
    for name in ("q", "v", "tau", "td"):
        assert np.array_equal(plain.record.signals[name], empty.record.signals[name])
    assert not np.array_equal(plain.record.signals["tau"], late.record.signals["tau"])


@pytest.mark.parametrize(("table", "problem"), [
    ({"latency": 0.001}, "unknown key(s) ['latency']"),
    ({"latency_s": -1e-3}, "latency_s must be"),
    ({"latency_s": math.nan}, "latency_s must be a number"),
    ({"latency_s": math.inf}, "latency_s must be"),
    ({"latency_s": "1ms"}, "latency_s must be a number"),
    ({"latency_s": True}, "latency_s must be a number"),
    ({"encoder_bits": 17.5}, "encoder_bits must be an integer"),
    ({"encoder_bits": 0}, "encoder_bits must be an integer"),
    ({"encoder_bits": 64}, "encoder_bits must be an integer"),
    ({"velocity": "estimated"}, "velocity must be one of"),
    ({"encoder_side": "motor"}, "encoder_side must be one of"),
    ({"feedback_period_s": 0.0}, "feedback_period_s must be"),
    ({"joint_stiffness": 0.0}, "joint_stiffness must be"),
    ({"joint_stiffness": [1e5, -1.0]}, "joint_stiffness must be"),
    ({"joint_damping": math.inf}, "joint_damping must be"),
    ({"torque_noise": [[0.1]]}, "torque_noise must be one number or a list"),
    ({"torque_noise": []}, "torque_noise must be one number or a list"),
    ({"rotor_inertia": 1e300}, "rotor_inertia = 1e+300 is above 10000"),
    ({"latency_s": 5.0}, "latency_s = 5 is above 1"),
    ({"joint_stiffness": [1e5, 1e13]}, "joint_stiffness = 1e+13 is above 1e+12 (inf for a rigid joint)"),
    ({"actuator_bandwidth_hz": 1e9}, "actuator_bandwidth_hz = 1e+09 is above 1e+06"),
])
def test_a_bad_hardware_table_is_refused_in_one_line(table, problem):
    with pytest.raises(FdoPinError) as refused:
        parse_hardware(table, "profile.toml")
    assert problem in str(refused.value) and "\n" not in str(refused.value)


def test_a_feedback_period_off_the_control_grid_and_a_wrong_joint_count_are_refused():
    robot = load_robot(PAPER_URDF)
    with pytest.raises(FdoPinError, match="not a multiple of the control period"):
        resolve(parse_hardware({"feedback_period_s": 1.5e-3}, "t"), robot, DT, 10, 0)
    with pytest.raises(FdoPinError, match="has 3 values but the robot has 2 joints"):
        resolve(parse_hardware({"torque_noise": [0.1, 0.1, 0.1]}, "t"), robot, DT, 10, 0)


def test_the_config_wins_over_the_sidecar_key_by_key(tmp_path):
    from fdo_pin.config import load_config

    urdf = tmp_path / "arm.urdf"
    urdf.write_text(PAPER_URDF.read_text())
    sidecar = PAPER_URDF.with_suffix(".toml").read_text()
    (tmp_path / "arm.toml").write_text(sidecar + "\n[hardware]\nlatency_s = 0.002\nencoder_bits = 16\n")
    (tmp_path / "profile.toml").write_text("[hardware]\nlatency_s = 0.001\n")
    robot = load_robot(urdf)
    assert robot.hardware == Hardware(latency_s=0.002, encoder_bits=16)
    merged = load_config(tmp_path / "profile.toml").hardware_for(robot)
    assert merged == Hardware(latency_s=0.001, encoder_bits=16)
    (tmp_path / "bad.toml").write_text("[hardware]\nlatency_s = -1\n")
    with pytest.raises(FdoPinError, match="bad.toml.*latency_s must be"):
        load_config(tmp_path / "bad.toml")


def _flexible_plant(robot, table: dict, substeps: int, dt: float = DT):
    from fdo_pin.sim.plant import PinocchioPlant, link_side

    drive = resolve(parse_hardware(table, "test"), robot, dt, 10, 0)
    return PinocchioPlant(link_side(robot, drive), substeps, "explicit", dt, drive=drive), drive


def test_one_flexible_link_is_the_closed_form_two_mass_oscillator(write_urdf):
    """No gravity (centre of mass on the axis), no friction, no torque: θ − q = x0 cos ωt with
    ω² = K (1/M + 1/B), the centre of mass M q + B θ fixed, and the energy ½Mq̇² + ½Bθ̇² + ½K(θ − q)² kept."""
    from conftest import joint, link, robot_xml

    robot = load_robot(write_urdf(robot_xml(joint("j", "base", "l1"), link("l1", com="0 0 0")), "one"))
    link_inertia, rotor_inertia, stiffness, x0 = 0.01, 0.03, 400.0, 0.02  # M = izz about the axis (isotropic)
    plant, _ = _flexible_plant(robot, {"joint_stiffness": stiffness, "rotor_inertia": rotor_inertia}, substeps=16)
    omega = math.sqrt(stiffness * (1 / link_inertia + 1 / rotor_inertia))
    q, v, rotor = np.zeros(1), np.zeros(1), np.array([[x0], [0.0]])
    energy = 0.5 * stiffness * x0**2
    for k in range(1, 400):  # 400 ms, ~15 periods of the 230 rad/s mode
        q, v, rotor, _ = plant.advance_flexible(q, v, rotor, np.zeros(1), (k - 1) * DT)
        x = x0 * math.cos(omega * k * DT)
        assert rotor[0, 0] - q[0] == pytest.approx(x, abs=1e-6 * x0)
        assert q[0] == pytest.approx(rotor_inertia * (x0 - x) / (link_inertia + rotor_inertia), abs=1e-6 * x0)
        kinetic = 0.5 * link_inertia * v[0] ** 2 + 0.5 * rotor_inertia * rotor[1, 0] ** 2
        assert kinetic + 0.5 * stiffness * (rotor[0, 0] - q[0]) ** 2 == pytest.approx(energy, rel=1e-6)


def _arm_energy(plant, drive, q, v, rotor) -> float:
    import pinocchio as pin

    model, data = plant.robot.model, plant.robot.model.createData()
    mass_matrix = pin.crba(model, data, q)
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    stretch = np.where(drive.flexible, rotor[0] - q, 0.0)
    return float(0.5 * v @ mass_matrix @ v + pin.computePotentialEnergy(model, data, q)
                 + 0.5 * np.sum(drive.rotor_inertia * rotor[1] ** 2) + 0.5 * np.sum(drive.spring_stiffness * stretch**2))


def test_a_flexible_arm_without_damping_or_friction_keeps_its_energy_and_converges_as_rk4():
    """UR5 under gravity, every joint flexible (D = 0), springs wound up at the start: link + rotor
    + spring energy is kept, to the RK4 error at the automatic substeps, 16× less or better at twice them."""
    from fdo_pin.sim.plant import explicit_substeps

    robot = load_robot("ur5")
    table = {"joint_stiffness": 5e3, "rotor_inertia": 0.02}
    q0 = np.array([0.3, -1.0, 1.2, 0.1, 0.4, 0.0])
    drive = resolve(parse_hardware(table, "test"), robot, DT, 10, 0)
    automatic = explicit_substeps(robot, None, q0, DT, drive)
    assert automatic > 1  # the springs set the step (no friction here)
    drifts = []
    for substeps in (automatic, 2 * automatic):
        plant, drive = _flexible_plant(robot, table, substeps)
        q, v, rotor = q0.copy(), np.zeros(6), np.array([q0 + 0.01, np.zeros(6)])
        start = _arm_energy(plant, drive, q, v, rotor)
        for k in range(300):
            q, v, rotor, _ = plant.advance_flexible(q, v, rotor, np.zeros(6), k * DT)
        assert np.abs(v).max() > 0.5  # it fell and the springs rang
        drifts.append(abs(_arm_energy(plant, drive, q, v, rotor) - start) / abs(start))
    assert drifts[0] < 1e-4 and drifts[1] < drifts[0] / 16


@pytest.mark.slow
def test_stiffer_springs_approach_the_rigid_run():
    """The paper arm (its 5 kg·m² armature as the rotor) under the paper's PD (the same gains on every
    drive): the flexible run's links approach the rigid run's as 1/K (over the first 0.5 s: ratios 8.8
    and 9.9, the stiffest gap 7e-6 rad)."""
    from fdo_pin.campaigns.paper import PAPER_GAINS, paper_gains
    from fdo_pin.experiment import run

    robot = load_robot(PAPER_URDF)
    scenario = replace(make_scenario(robot, "paper"), duration=0.5)
    rigid = run(robot, "pd", scenario, paper_gains(), PAPER_GAINS, plant="pinocchio").record.signals["q"]
    gaps = []
    for stiffness in (1e5, 1e6, 1e7):
        hardware = parse_hardware({"joint_stiffness": stiffness, "joint_damping": 20.0}, "test")
        flexible = run(robot, "pd", replace(scenario, hardware=hardware), paper_gains(), PAPER_GAINS,
                       plant="pinocchio").record.signals["q"]
        gaps.append(np.abs(flexible - rigid).max())
    assert gaps[0] > 0 and gaps[1] < gaps[0] / 5 and gaps[2] < gaps[1] / 5 and gaps[2] < 1e-5
