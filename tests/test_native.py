"""The native plant and loop against the pinocchio plant (same integrator settings), against a
fine-step reference, and on faults."""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_URDF, joint, link, native_step, needs_c_compiler, robot_xml, tree_urdf

from fdo_pin.config import override_scenario
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.design import command_delay
from fdo_pin.control.gains import controller_values
from fdo_pin.deploy.codegen import controller_prefix
from fdo_pin.errors import FdoPinError
from fdo_pin.experiment import run
from fdo_pin.model.disturbances import Friction
from fdo_pin.model.dynamics import TreeModel, crba, rnea, tree_solve
from fdo_pin.model.hardware import parse_hardware
from fdo_pin.model.robot import load_robot
from fdo_pin.model.spatial import SX
from fdo_pin.sim.native import native_library, plant_functions, true_tree
from fdo_pin.sim.plant import Mismatch
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.simulate import MemorySink, RunStopped, simulate

pytestmark = needs_c_compiler

FIGURES = ("rms", "max_abs_error_after_1s", "max_abs_error_steady", "torque_hf_rms", "torque_total_variation",
           "disturbance_estimation_rms", "saturated_fraction")


def _figures_agree(a: dict, b: dict, rtol: float) -> None:
    for key in FIGURES:
        if b[key] is None:
            assert a[key] is None, key
            continue
        x, y = np.atleast_1d(np.asarray(a[key], float)), np.atleast_1d(np.asarray(b[key], float))
        assert np.all(np.abs(x - y) <= rtol * np.abs(y)), (key, x, y)


def _native_and_pinocchio(robot, scenario, controller="fdo-ntsmc", scheme="auto"):
    built = build_controller(robot, controller, function_name=controller_prefix(robot, controller),
                             command_delay=command_delay(robot, scenario.dt, scenario.hardware))  # as run() builds it
    step = native_step(robot, built)
    native = run(robot, controller, scenario, plant="native", friction_scheme=scheme)
    reference = run(robot, controller, scenario, plant="pinocchio", friction_scheme=scheme, step_function=step,
                    backend="compiled")
    assert native.record.info.substeps == reference.record.info.substeps
    return native, reference


@pytest.mark.slow
@pytest.mark.parametrize("case", ["paper_2dof", "ur5", "tree", "one_joint"])
def test_native_and_pinocchio_agree_to_1e_9_on_every_reported_figure(case, write_urdf):
    if case == "one_joint":  # n = 1: the loop's C must compile (-Werror) for the smallest arm too
        robot = load_robot(write_urdf(robot_xml(joint("j", "base", "l1", axis="0 1 0"), link("l1")), "one_joint"))
        scenario = replace(make_scenario(robot, "stress"), duration=1.3)
    elif case == "tree":  # branched, with prismatic and continuous joints; noise and an encoder; a payload
        robot = load_robot(write_urdf(tree_urdf(), "tree"))
        scenario = override_scenario(make_scenario(robot, "stress"), {"duration": 1.3, "position_noise_std": 1e-5,
                                                                       "velocity_noise_std": 1e-4,
                                                                       "encoder_resolution": 1e-6}, "test")
        scenario = replace(scenario, mismatch=Mismatch(payload_kg=0.3, mass_scale=0.9, armature_scale=1.5))
    elif case == "ur5":  # stiff friction: the IMEX scheme
        robot = load_robot("ur5")
        scenario = replace(make_scenario(robot, "stress"), duration=1.3)
    else:
        robot = load_robot(PAPER_URDF)
        scenario = replace(make_scenario(robot, "paper"), duration=2.5)
    native, reference = _native_and_pinocchio(robot, scenario)
    _figures_agree(native.summary, reference.summary, 1e-9)
    assert native.record.status == reference.record.status == "complete"
    assert np.allclose(native.record.signals["q"], reference.record.signals["q"], rtol=0, atol=1e-12)
    if case == "ur5":
        assert native.record.info.friction_scheme == "imex"


DT = 1e-3  # the control period of the scenarios below
FLEXIBLE = {"joint_stiffness": 2e4, "joint_damping": 50.0}  # per arm below: the shoulders and elbows' springs
FLEXIBLE_ARMS = {"paper_2dof": {},  # its armature, 5 kg·m², is the rotor inertia
                 "ur5": {"joint_stiffness": [2e4, 2e4, 1e4, math.inf, math.inf, math.inf], "rotor_inertia": 0.05},
                 "panda": {"joint_stiffness": [2e4] * 4 + [math.inf] * 3, "rotor_inertia": 0.05}}
ALL_OF_THE_DRIVE = {"latency_s": 1.5 * DT, "feedback_period_s": 3 * DT, "encoder_bits": 16, "velocity": "difference",
                    "velocity_filter_hz": 150.0, "actuator_bandwidth_hz": 250.0, "torque_noise": 0.05}
DRIVE_PROFILES = {  # name: ([hardware] table, controller)
    "latency_fraction": ({"latency_s": 0.4 * DT}, "fdo-ntsmc"),
    "latency_2.5_periods": ({"latency_s": 2.5 * DT}, "fdo-ntsmc"),
    "feedback_every_3": ({"feedback_period_s": 3 * DT}, "fdo-ntsmc"),
    "encoder_difference_filter": ({"encoder_bits": 16, "velocity": "difference", "velocity_filter_hz": 150.0},
                                  "fdo-ntsmc"),
    "current_loop": ({"actuator_bandwidth_hz": 250.0}, "fdo-ntsmc"),
    "torque_noise": ({"torque_noise": 0.05}, "fdo-ntsmc"),
    "all": (ALL_OF_THE_DRIVE, "fdo-ntsmc"),
    # flexible joints under PD, damped (ζ ≈ 0.1 on UR5's shoulder): a nearly undamped link read from the
    # rotor side grows under every law, and a closed loop that amplifies rounding cannot compare two plants
    "flexible": (FLEXIBLE, "pd"),
    "flexible_encoder_on_link_and_all": ({**FLEXIBLE, **ALL_OF_THE_DRIVE, "encoder_side": "link"}, "pd"),
}


@pytest.mark.slow
@pytest.mark.parametrize("arm", ["paper_2dof", "ur5", "panda"])
@pytest.mark.parametrize("profile", list(DRIVE_PROFILES))
def test_native_and_pinocchio_agree_to_1e_9_with_a_drive(arm, profile):
    """The drive's arithmetic (fdo_pin.sim.drive) in C against Python, flexible joints included."""
    if arm == "panda" and profile not in ("all", "flexible_encoder_on_link_and_all"):
        pytest.skip("the 7-DOF arm runs the combined profiles only (each effect runs on the 2- and 6-DOF arms)")
    table, controller = DRIVE_PROFILES[profile]
    if "joint_stiffness" in table:
        table = {**table, **FLEXIBLE_ARMS[arm]}
    robot = load_robot(PAPER_URDF if arm == "paper_2dof" else arm)
    scenario = make_scenario(robot, "paper" if arm == "paper_2dof" else "stress")
    assert scenario.dt == DT
    scenario = replace(scenario, duration=2.5 if arm == "paper_2dof" else 1.2,
                       hardware=parse_hardware(table, "test"))
    native, reference = _native_and_pinocchio(robot, scenario, controller)
    _figures_agree(native.summary, reference.summary, 1e-9)
    assert native.record.status == reference.record.status == "complete"
    # 2.5 periods of latency make FDO-NTSMC's loop on UR5 amplify rounding: 5e-12 rad, 3e-8 N·m at 1.2 s
    assert np.allclose(native.record.signals["q"], reference.record.signals["q"], rtol=0, atol=1e-10)
    assert np.allclose(native.record.signals["tau"], reference.record.signals["tau"], rtol=0, atol=1e-6)
    ideal = run(robot, controller, replace(scenario, hardware=parse_hardware({}, "test")), plant="native")
    assert not np.allclose(native.record.signals["tau"], ideal.record.signals["tau"], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_imex_reports_the_figures_of_a_fine_step_explicit_reference_on_light_links():
    robot = load_robot("z1")  # light wrist links: explicit RK4 needs ~10³ substeps, IMEX ~20
    scenario = replace(make_scenario(robot, "stress"), duration=1.2)
    reference = run(robot, "ntsmc", scenario, plant="native", friction_scheme="explicit")
    imex = run(robot, "ntsmc", scenario, plant="native", friction_scheme="imex")
    assert reference.record.info.substeps > 50 * imex.record.info.substeps
    _figures_agree(imex.summary, reference.summary, 0.01)


@pytest.mark.slow
@pytest.mark.parametrize("arm, scenario_name", [("ur5", "stress"), ("paper_3joint", "section7")])
def test_imex_holds_every_figure_within_1_percent_of_the_reference_through_the_reversals(arm, scenario_name):
    """At the run's fixed count, a figure moves by more than 1 % where the joints reverse (UR5's
    disturbance-estimation RMS, the Section 7 arm's steady error); with the reversals' extra substeps
    (fdo_pin.sim.plant.ReversalSubsteps) every figure holds within 1 % of the fine-step reference."""
    robot = load_robot(arm, lock={"joint3": 0.0} if arm == "paper_3joint" else None)
    scenario = make_scenario(robot, scenario_name)
    reference = run(robot, "fdo-ntsmc", scenario, plant="native", friction_scheme="explicit")
    imex = run(robot, "fdo-ntsmc", scenario, plant="native", friction_scheme="imex")
    fixed = run(robot, "fdo-ntsmc", replace(scenario, substeps=imex.record.info.substeps), plant="native",
                friction_scheme="imex")
    _figures_agree(imex.summary, reference.summary, 0.01)
    with pytest.raises(AssertionError, match="disturbance_estimation_rms|max_abs_error_steady"):
        _figures_agree(fixed.summary, reference.summary, 0.01)


def _controller(robot, name):
    return build_controller(robot, name, function_name=controller_prefix(robot, name))


def test_a_nan_measurement_stops_the_native_run_before_any_torque():
    robot = load_robot(PAPER_URDF)
    scenario = replace(make_scenario(robot, "paper"), duration=0.3, q0=np.array([0.1, np.nan]))
    controller = _controller(robot, "pd")
    memory = MemorySink(scenario.steps + 1, robot.dof)
    with pytest.raises(RunStopped, match="measured state is not finite at t = 0.0000 s .*'joint2'"):
        simulate(robot, controller, controller_values(robot, controller, scenario.dt), scenario, [memory], plant="native")
    assert memory.count == 0 and memory.status.startswith("stopped")


def test_a_faulty_step_stops_the_native_run_where_the_python_loop_stops():
    robot = load_robot(PAPER_URDF)
    scenario = replace(make_scenario(robot, "paper"), duration=0.3)
    scenario = replace(scenario, q0=np.array([2e8, 0.0]))  # finite, but beyond the step's input bound (1e8 rad)
    controller = _controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, scenario.dt)
    for plant in ("native", "pinocchio"):
        memory = MemorySink(scenario.steps + 1, robot.dof)
        with pytest.raises(RunStopped, match="step failed at t = 0.0000 s: a measured state or reference is not "
                                             "finite or exceeds 1e8"):
            simulate(robot, controller, values, scenario, [memory], plant=plant)
        assert memory.count == 0, plant


def test_the_native_run_is_a_function_of_its_arguments_and_reports_progress():
    robot = load_robot(PAPER_URDF)
    scenario = replace(make_scenario(robot, "paper"), duration=1.0)
    controller = _controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, scenario.dt)
    records = []
    for _ in range(2):
        memory, seen = MemorySink(scenario.steps + 1, robot.dof), []
        simulate(robot, controller, values, scenario, [memory], plant="native",
                 progress=lambda done, total: seen.append((done, total)))
        records.append(memory)
        assert seen == [(250, 1001), (500, 1001), (750, 1001), (1000, 1001), (1001, 1001)]
    assert np.array_equal(records[0].signals["tau"], records[1].signals["tau"])


def test_the_native_loop_refuses_a_controller_named_otherwise_and_arrays_of_the_wrong_size():
    """The C loop reads fixed sizes through raw pointers: a controller whose C symbols are not the
    loop's, or an input array that does not broadcast to the size read, is refused by name (a
    scalar friction coefficient is broadcast to every joint, as numpy does in the Python plant)."""
    from fdo_pin.sim.native import NativeRun
    from fdo_pin.sim.plant import prepare_run

    robot = load_robot(PAPER_URDF)
    with pytest.raises(FdoPinError, match="controller: the native plant needs it built with "
                                          "function_name='paper_2dof_pd'"):
        native_library(robot, build_controller(robot, "pd"))
    controller = _controller(robot, "pd")
    scenario = replace(make_scenario(robot, "paper"), duration=0.01)
    inputs = prepare_run(robot, scenario)
    params = controller.layout.pack(controller_values(robot, controller, scenario.dt))
    library = native_library(robot, controller)
    with pytest.raises(FdoPinError, match=r"params: the native loop reads shape \(\d+,\), got \(3,\)"):
        NativeRun(library, np.zeros(3), inputs, scenario.q0, scenario.v0, np.zeros(0))
    scalar = replace(inputs, friction=Friction(np.array(0.1), np.array(0.0)))
    vector = replace(inputs, friction=Friction(np.full(2, 0.1), np.zeros(2)))
    runs = [NativeRun(library, params, given, scenario.q0, scenario.v0, np.zeros(0)) for given in (scalar, vector)]
    for native in runs:
        assert native.advance(inputs.times.size) == (0, 0)
    assert np.array_equal(runs[0].record.tau, runs[1].record.tau)
    assert np.isfinite(runs[0].record.tau).all()


def test_native_and_pinocchio_agree_where_the_friction_solve_takes_majorized_steps(write_urdf, monkeypatch):
    """Two coaxial joints, a light link (10⁻⁴ kg·m²) under a heavy one (0.5 kg·m²): M has a heavy mode
    and a light one (cond 10⁴) sharing both joints. Started spinning along the light mode (q̇ = (2, −2),
    the heavy link still) with v_s = 1 mm/s, Newton's line search fails and the solve takes
    majorize–minimize steps (counted in the Python plant); the C loop's steps give the same run."""
    from fdo_pin.sim import plant

    inertial = '<inertial><origin xyz="0 0 0"/><mass value="{m}"/><inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" ' \
               'iyz="0" izz="{i}"/></inertial>'
    chain = "".join(
        f'<link name="l{k}">{inertial.format(m=m, i=i)}</link>'
        f'<joint name="j{k}" type="revolute"><parent link="{parent}"/><child link="l{k}"/><origin xyz="0 0 0"/>'
        f'<axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="5" velocity="10"/></joint>'
        for k, (parent, m, i) in enumerate((("base", 0.01, 1e-4), ("l0", 1.0, 0.5))))
    robot = load_robot(write_urdf(f'<?xml version="1.0"?><robot name="coaxial"><link name="base"/>{chain}</robot>',
                                  "coaxial"))
    scenario = replace(make_scenario(robot, "hold"), duration=0.2, v0=np.array([2.0, -2.0]),
                       friction=Friction(np.zeros(2), np.ones(2), 1e-3))
    original, majorized = plant._majorized_step, []

    def counted(*args):
        majorized.append(args)
        return original(*args)

    monkeypatch.setattr(plant, "_majorized_step", counted)
    native, reference = _native_and_pinocchio(robot, scenario, "pd")
    assert majorized
    assert native.record.status == reference.record.status == "complete"
    for signal in ("q", "v", "tau"):
        assert np.allclose(native.record.signals[signal], reference.record.signals[signal], rtol=0, atol=1e-9), signal


def test_the_plant_functions_read_sin_and_cos_of_q_from_their_trig_input(write_urdf):
    """On a branched tree with a prismatic and a continuous joint: no sin or cos left in the generated
    plant Functions, which equal the Functions of q they are rewritten from (CRBA and RNEA of the
    true tree, built here from q), and the tree solve, split into factor and apply, inverts M + diag(w)
    (M's sparsity) bit for bit as the unsplit tree solve does."""
    robot = load_robot(write_urdf(tree_urdf(), "tree"))
    n = robot.dof
    mass, ddq, forward, nominal_ddq, factor, apply = plant_functions(robot, "tree_plant")
    for function in (mass, ddq, forward, nominal_ddq):
        ops = {function.instruction_id(k) for k in range(function.n_instructions())}
        assert not ops & {ca.OP_SIN, ca.OP_COS}, function.name()
    rng = np.random.default_rng(3)
    q, v, tau = rng.uniform(-1.5, 1.5, (3, n))
    plant = np.concatenate([rng.uniform(0.5, 1.5, n), [0.4], rng.uniform(0.5, 1.5, n)])
    trig = np.concatenate([np.cos(q), np.sin(q)])
    symbols = SX.sym("q", n), SX.sym("v", n), SX.sym("plant", 2 * n + 1)
    tree = true_tree(TreeModel.from_robot(robot), symbols[2])
    expected_mass = ca.Function("m", [symbols[0], symbols[2]], [crba(tree, symbols[0])])(q, plant).full()
    bias = ca.Function("b", list(symbols), [rnea(tree, symbols[0], symbols[1], SX.zeros(n, 1))])(q, v, plant).full()
    mass_value = mass(q, trig, plant).full()
    assert np.allclose(mass_value, expected_mass, rtol=1e-14, atol=1e-14)
    acceleration = ddq(q, trig, v, tau, plant, mass_value).full().ravel()
    assert np.allclose(mass_value @ acceleration, tau - bias.ravel(), rtol=1e-12, atol=1e-12)
    assert np.allclose(forward(q, trig, v, tau, plant).full().ravel(), acceleration, rtol=1e-12, atol=1e-12)
    jacobian = mass_value + np.diag(rng.uniform(0.0, 2.0, n))
    solved = apply(factor(jacobian), tau).full().ravel()
    assert np.allclose(jacobian @ solved, tau, rtol=1e-12, atol=1e-12)
    matrix, rhs = SX.sym("J", n, n), SX.sym("b", n)
    unsplit = ca.Function("solve", [matrix, rhs], [tree_solve(TreeModel.from_robot(robot), matrix, rhs)])
    assert np.array_equal(solved, unsplit(jacobian, tau).full().ravel())
    nominal = TreeModel.from_robot(robot)
    nominal_mass = ca.Function("m", [symbols[0]], [crba(nominal, symbols[0])])(q).full()
    nominal_bias = ca.Function("b", list(symbols[:2]), [rnea(nominal, *symbols[:2], SX.zeros(n, 1))])(q, v).full()
    nominal_acceleration = nominal_ddq(q, trig, v, tau).full().ravel()
    assert np.allclose(nominal_mass @ nominal_acceleration, tau - nominal_bias.ravel(), rtol=1e-12, atol=1e-12)
