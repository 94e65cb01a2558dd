"""`fdo-pin codegen`: a folder that builds with make and CMake, whose closed loop matches Python's
RMS, whose C++ class matches the C API, and whose installed CMake package a consumer finds."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER_URDF, needs_c_compiler

from fdo_pin.cli import main
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.controllers.base import STATUS_BAD_INPUT
from fdo_pin.control.gains import controller_values
from fdo_pin.deploy.bundle import cxx_class_name
from fdo_pin.deploy.codegen import controller_prefix
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario

pytestmark = needs_c_compiler


def test_codegen_make_and_closed_loop_rms_matches_python(tmp_path, capfd):
    out = tmp_path / "out"
    assert main(["codegen", str(PAPER_URDF), "-o", str(out)]) == 0
    capfd.readouterr()
    names = {p.name for p in out.iterdir()}
    assert {"Makefile", "CMakeLists.txt", "closed_loop.c", "closed_loop_config.h", "paper_2dof_dynamics.c",
            "paper_2dof_dynamics.h", "paper_2dof_fdo_ntsmc.c", "paper_2dof_fdo_ntsmc_step.h"} <= names
    subprocess.run(["make", "-C", str(out)], check=True, capture_output=True)
    printed = subprocess.run([str(out / "closed_loop")], check=True, capture_output=True, text=True).stdout
    line = next(line for line in printed.splitlines() if line.startswith("rms:"))
    c_rms = np.array([float(x) for x in line.split()[1:]])
    robot = load_robot(PAPER_URDF)
    python_rms = np.array(run(robot, "fdo-ntsmc", make_scenario(robot, "paper")).summary["rms"])
    assert np.allclose(c_rms, python_rms, rtol=1e-9, atol=0), (c_rms, python_rms)  # RMS of ~1e-7 rad: relative
    header = (out / "paper_2dof_fdo_ntsmc_step.h").read_text()
    assert "#define PAPER_2DOF_FDO_NTSMC_PARAM_EPSILON" in header and "PAPER_2DOF_FDO_NTSMC_DEFAULT_PARAMS {" in header


def test_every_generated_header_declares_its_functions_extern_c(tmp_path, capfd):
    out = tmp_path / "out"
    assert main(["codegen", "paper_2dof", "-o", str(out), "--controller", "fdo-ntsmc", "--controller", "pd",
                 "--json"]) == 0
    document = json.loads(capfd.readouterr().out)
    assert document["controllers"] == ["fdo-ntsmc", "pd"] and len(document["files"]) == len(list(out.iterdir()))
    headers = sorted(p for p in out.glob("*.h") if p.name != "closed_loop_config.h")  # that one: #defines only
    assert len(headers) == 5  # dynamics, and per controller the CasADi header and the API header
    for header in headers:
        text = header.read_text()
        opened, closed = text.index('extern "C" {'), text.rindex('} /* extern "C" */')
        declarations = [m.start() for m in re.finditer(r"^(?:int|void|casadi_\w+|const \w+\*?) \w+\(", text, re.M)]
        assert declarations and all(opened < at < closed for at in declarations), header.name
    step_header = (out / "paper_2dof_fdo_ntsmc_step.h").read_text()
    assert "#define PAPER_2DOF_FDO_NTSMC_STATUS_OK 0" in step_header
    for function in ("_step(", "_initial_state_from(", "_step_io("):  # each entry point states its status
        line = next(line for line in step_header.splitlines() if line.startswith("int ") and function in line)
        above = step_header[: step_header.index(line)].splitlines()[-1] + line
        assert "STATUS_OK" in above or "status" in above, function


CXX_DRIVER = r"""
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <new>
#include "PREFIX_controller.hpp"

static std::size_t allocations = 0;
void* operator new(std::size_t size) {
  ++allocations;
  if (void* p = std::malloc(size ? size : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

using Controller = fdo_pin::CLASS;
constexpr std::size_t n = Controller::dof;
static double inputs[STEPS][5][n];

int main() {
  for (auto& row : inputs)
    for (auto& block : row)
      for (double& x : block)
        if (std::scanf("%lf", &x) != 1) return 3;
  static Controller controller;
  if (controller.init(Controller::default_params()) != UPPER_STATUS_OK) return 4;
  Controller::Params params = Controller::default_params();
  static double state[UPPER_STATE_SIZE + 1], next[UPPER_STATE_SIZE + 1], tau[n], diagnostics[UPPER_DIAGNOSTICS_SIZE];
  static PREFIX_workspace work;
  const double v0[n] = {0};
  if (PREFIX_initial_state_from(v0, params.data(), state, &work) != UPPER_STATUS_OK) return 5;
  const std::size_t before = allocations;
  int mismatches = 0;
  for (int k = 0; k < STEPS; ++k) {
    Controller::Joints q, v, q_ref, v_ref, a_ref;
    Controller::Joints* blocks[5] = {&q, &v, &q_ref, &v_ref, &a_ref};
    for (int b = 0; b < 5; ++b) std::memcpy(blocks[b]->data(), inputs[k][b], sizeof(double) * n);
    const Controller::Joints& out = controller.update(q, v, q_ref, v_ref, a_ref);
    const int status = PREFIX_step(inputs[k][0], inputs[k][1], inputs[k][2], inputs[k][3], inputs[k][4], state,
                                   params.data(), tau, next, diagnostics, &work);
    std::memcpy(state, next, sizeof(state));
    if (status != controller.status() || std::memcmp(out.data(), tau, sizeof(tau)) != 0) ++mismatches;
    for (double x : out) std::printf("%.17g ", x);
    std::printf("\n");
  }
  Controller::Joints bad{}, zero{};
  bad[0] = std::nan("");
  const Controller::Joints& safe = controller.update(bad, zero, zero, zero, zero);
  std::printf("fault %d %g %g\n", controller.status(), safe[0], safe[n - 1]);
  controller.reset();
  std::printf("allocations %zu mismatches %d\n", allocations - before, mismatches);
  return 0;
}
"""


def test_cxx_class_links_with_werror_matches_the_c_api_and_casadi_and_allocates_nothing(tmp_path, capfd):
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    robot = load_robot("paper_2dof")
    out = tmp_path / "out"
    assert main(["codegen", "paper_2dof", "-o", str(out)]) == 0
    capfd.readouterr()
    prefix = controller_prefix(robot, "fdo-ntsmc")
    steps = 200
    driver = tmp_path / "driver.cpp"
    driver.write_text(CXX_DRIVER.replace("PREFIX", prefix).replace("CLASS", cxx_class_name(prefix))
                      .replace("UPPER", prefix.upper()).replace("STEPS", str(steps)))
    program = tmp_path / "driver"
    sources = [str(p) for p in out.glob("*.c") if p.name != "closed_loop.c"]
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-c", *sources], cwd=tmp_path, check=True)
    subprocess.run(["g++", "-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{out}", str(driver),
                    *map(str, tmp_path.glob("*.o")), "-o", str(program), "-lm"], check=True, capture_output=True)

    t = np.arange(steps) * 1e-3
    q_ref = np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t)], axis=1)
    v_ref = np.stack([2 * np.cos(2 * t), -1.5 * np.sin(3 * t)], axis=1)
    a_ref = np.stack([-4 * np.sin(2 * t), -4.5 * np.cos(3 * t)], axis=1)
    rng = np.random.default_rng(1)
    q, v = q_ref + 0.05 * rng.standard_normal(q_ref.shape), v_ref + 0.1 * rng.standard_normal(v_ref.shape)
    blocks = np.stack([q, v, q_ref, v_ref, a_ref], axis=1)  # (steps, 5, n)
    result = subprocess.run([str(program)], input="\n".join(" ".join(repr(float(x)) for x in row.ravel()) for row in blocks),
                            capture_output=True, text=True, check=True)
    lines = result.stdout.splitlines()
    assert lines[-1] == "allocations 0 mismatches 0"  # bit-equal to the C API; no operator new in update()
    assert lines[-2] == f"fault {STATUS_BAD_INPUT} 0 0"  # a NaN measurement: the status says so, tau is zero
    cxx_tau = np.array([[float(x) for x in line.split()] for line in lines[:-2]])

    controller = build_controller(robot, "fdo-ntsmc")
    params = controller.layout.pack(controller_values(robot, controller, make_scenario(robot, "paper").dt))
    state = np.asarray(controller.initial(np.zeros(robot.dof), params)[0]).ravel()
    for k in range(steps):
        tau, state, *_ = (np.asarray(x).ravel() for x in controller.step(q[k], v[k], q_ref[k], v_ref[k], a_ref[k],
                                                                           state, params))
        assert np.allclose(cxx_tau[k], tau, rtol=1e-12, atol=1e-12), k


UR5_DRIVE = """[hardware]
latency_s = 0.002
velocity = "difference"
encoder_bits = 16
"""


@pytest.fixture(scope="module")
def ur5_made(tmp_path_factory):
    """``fdo-pin codegen ur5`` (fdo-ntsmc and ndo-ntsmc, a config naming a drive), built by ``make``."""
    folder = tmp_path_factory.mktemp("ur5")
    config, out = folder / "drive.toml", folder / "ur5"
    config.write_text(UR5_DRIVE)
    assert main(["codegen", "ur5", "-o", str(out), "--controller", "fdo-ntsmc", "--controller", "ndo-ntsmc",
                 "--config", str(config)]) == 0
    subprocess.run(["make", "-C", str(out), "-j", "2"], check=True, capture_output=True)
    return out


@pytest.mark.slow
def test_cmake_builds_the_makefiles_library_installs_it_and_a_consumer_finds_the_package(ur5_made, tmp_path):
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed: the generated CMake project cannot be configured")
    out = ur5_made
    assert (out / "ur5_ndo_ntsmc_step.h").is_file() and (out / "ur5_ndo_ntsmc_controller.hpp").is_file()
    build, prefix = tmp_path / "build", tmp_path / "prefix"
    configured = subprocess.run(["cmake", "-S", str(out), "-B", str(build), f"-DCMAKE_INSTALL_PREFIX={prefix}"],
                                check=True, capture_output=True, text=True)
    cache = (build / "CMakeCache.txt").read_text()
    assert "CMAKE_BUILD_TYPE:STRING=Release" in cache, configured.stdout  # the default build type
    subprocess.run(["cmake", "--build", str(build), "-j", "2"], check=True, capture_output=True)
    libraries = {"libur5_fdo_pin.a", "libur5_fdo_pin.so"}
    assert {p.name for p in out.glob("lib*")} == {p.name for p in build.glob("lib*")} == libraries  # make = CMake
    for name in libraries:  # and both hold every controller
        for built in (out / name, build / name):
            symbols = subprocess.run(["nm", "--defined-only", str(built)], capture_output=True, text=True,
                                     check=True).stdout
            assert " T ur5_fdo_ntsmc_step\n" in symbols and " T ur5_ndo_ntsmc_step\n" in symbols, built
    subprocess.run(["cmake", "--install", str(build)], check=True, capture_output=True)
    assert {p.name for p in (prefix / "lib").glob("lib*")} == libraries
    assert (prefix / "include" / "ur5_fdo_pin" / "ur5_fdo_ntsmc_controller.hpp").is_file()

    consumer = tmp_path / "consumer"
    consumer.mkdir()
    (consumer / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.16)\nproject(consumer LANGUAGES C CXX)\n"
        "set(CMAKE_CXX_STANDARD 17)\nfind_package(ur5_fdo_pin 0.1 REQUIRED)\n"
        "foreach(kind static shared)\n  add_executable(use_$${kind} main.cpp)\n"
        "  target_compile_options(use_$${kind} PRIVATE -Wall -Wextra -Werror)\n"
        "  target_link_libraries(use_$${kind} PRIVATE ur5_fdo_pin::$${kind})\nendforeach()\n".replace("$$", "$"))
    (consumer / "main.cpp").write_text(
        '#include <cstdio>\n#include "ur5_fdo_ntsmc_controller.hpp"\n'
        "int main() {\n  fdo_pin::Ur5FdoNtsmc controller;\n  if (controller.init(controller.default_params())) return 1;\n"
        "  fdo_pin::Ur5FdoNtsmc::Joints zero{}, q{};\n  q[1] = -1.0;\n"
        "  const auto& tau = controller.update(q, zero, q, zero, zero);\n"
        '  std::printf("%d %.17g\\n", controller.status(), tau[1]);\n  return 0;\n}\n')
    consumer_build = tmp_path / "consumer-build"
    subprocess.run(["cmake", "-S", str(consumer), "-B", str(consumer_build), f"-DCMAKE_PREFIX_PATH={prefix}"],
                   check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(consumer_build)], check=True, capture_output=True)
    printed = [subprocess.run([str(consumer_build / f"use_{kind}")], capture_output=True, text=True,
                              check=True).stdout.split() for kind in ("static", "shared")]
    assert printed[0] == printed[1] and printed[0][0] == "0"
    robot = load_robot("ur5")  # the same first step in Python: holding the arm at q = (0, -1, 0, ...) at rest
    controller = build_controller(robot, "fdo-ntsmc")
    params = controller.layout.pack(controller_values(robot, controller, make_scenario(robot, "paper").dt))
    q, zero = np.zeros(robot.dof), np.zeros(robot.dof)
    q[1] = -1.0
    state = controller.initial(zero, params)[0]
    tau = np.asarray(controller.step(q, zero, q, zero, zero, state, params)[0]).ravel()
    assert float(printed[0][1]) == pytest.approx(tau[1], rel=1e-12) and abs(tau[1]) > 1.0  # gravity, N·m


ROS2_DRIVER = r"""
#include <cmath>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>
#include "PREFIX_controller.hpp"

using Controller = fdo_pin::CLASS;

static std::vector<std::string> read_names() {
  std::size_t count = 0;
  std::cin >> count;
  std::vector<std::string> names(count);
  for (std::string& name : names) std::cin >> name;
  return names;
}

static void print_efforts(const char* tag, int status, const std::vector<double>& efforts) {
  std::printf("%s %d", tag, status);
  for (double effort : efforts) std::printf(" %.17g", effort);
  std::printf("\n");
}

int main() {
  const std::vector<std::string> state_names = read_names(), command_names = read_names();
  const std::vector<std::string> reference_names = read_names();
  std::size_t steps = 0;
  std::cin >> steps;
  std::vector<double> states(state_names.size()), efforts(command_names.size(), 777.0);
  std::vector<Controller::StateInterface> state_list;
  std::vector<Controller::CommandInterface> command_list;
  for (std::size_t i = 0; i < states.size(); ++i) state_list.push_back({state_names[i], &states[i]});
  for (std::size_t i = 0; i < efforts.size(); ++i) command_list.push_back({command_names[i], &efforts[i]});

  for (std::string_view name : Controller::joint_names) std::printf("joint %.*s\n", int(name.size()), name.data());
  for (std::size_t i = 0; i < UPPER_DOF; ++i) std::printf("c_joint %s\n", PREFIX_joint_names[i]);
  std::printf("drive %s\nperiod %.17g\n", UPPER_DESIGN_DRIVE, UPPER_DESIGN_CONTROL_PERIOD_S);

  const double period = UPPER_DESIGN_CONTROL_PERIOD_S;
  Controller controller;
  print_efforts("inactive", controller.update(0.0, period), efforts);
  controller.on_configure();
  for (std::size_t k = 0; k < steps; ++k) {
    for (double& value : states) std::cin >> value;
    Controller::Joints reference[3];
    for (auto& block : reference)
      for (const std::string& joint : reference_names) {
        const std::size_t i = Controller::joint_index(joint);
        if (i == Controller::dof) return 3;
        std::cin >> block[i];
      }
    if (!std::cin) return 4;
    if (k == 0) std::printf("activate %d\n", controller.on_activate(state_list, command_list));
    controller.set_reference(reference[0], reference[1], reference[2]);
    print_efforts("step", controller.update(k * period, period), efforts);
  }
  states[0] = std::nan("");
  print_efforts("fault", controller.update(steps * period, period), efforts);

  // Refused: the first state interface missing, given twice, with a null value; the first command missing.
  std::vector<Controller::StateInterface> missing(state_list.begin() + 1, state_list.end()), twice = state_list;
  std::vector<Controller::StateInterface> null_value = state_list;
  std::vector<Controller::CommandInterface> no_command(command_list.begin() + 1, command_list.end());
  twice.push_back(state_list[0]);
  null_value[0].value = nullptr;
  const std::vector<Controller::StateInterface>* variants[4] = {&missing, &twice, &null_value, &state_list};
  for (int v = 0; v < 4; ++v) {
    for (double& effort : efforts) effort = 777.0;
    Controller refused;
    refused.on_configure();
    const int activated = v < 3 ? refused.on_activate(*variants[v], command_list) : refused.on_activate(*variants[v], no_command);
    const std::string_view failed = refused.failed_interface();
    std::printf("refused %d %d %.*s", activated, refused.active(), int(failed.size()), failed.data());
    print_efforts("", refused.update(0.0, period), efforts);
  }
  return 0;
}
"""


def ur5_program(source: str, made: Path, program: Path) -> Path:
    """``source`` (a C++17 driver naming PREFIX, CLASS and UPPER for UR5's fdo-ntsmc) built against the
    folder ``made`` with AddressSanitizer and UBSan, every warning an error; the program's path."""
    prefix = controller_prefix(load_robot("ur5"), "fdo-ntsmc")
    driver = program.with_suffix(".cpp")
    driver.write_text(source.replace("PREFIX", prefix).replace("CLASS", cxx_class_name(prefix))
                      .replace("UPPER", prefix.upper()))
    subprocess.run(["g++", "-std=c++17", "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-fsanitize=address,undefined",
                    "-fno-sanitize-recover=all", f"-I{made}", str(driver), str(made / "libur5_fdo_pin.a"),
                    "-o", str(program), "-lm"], check=True, capture_output=True)
    return program


@pytest.mark.slow
def test_a_cxx17_program_maps_ros2_control_interfaces_by_joint_name_and_matches_the_python_step(ur5_made, tmp_path):
    """Knowing only the generated header: state and command interfaces in a shuffled order (with
    interfaces of another joint and another type) are mapped by name, the efforts equal the CasADi
    step's; a missing, duplicate or null interface is refused with its status and writes no effort."""
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    from fdo_pin.deploy.codegen import INTERFACE_STATUS

    robot = load_robot("ur5")
    program = ur5_program(ROS2_DRIVER, ur5_made, tmp_path / "ros2")

    n, steps, rng = robot.dof, 60, np.random.default_rng(7)
    required = [f"{joint}/{kind}" for joint in robot.joint_names for kind in ("position", "velocity")]
    shuffled = [required[i] for i in rng.permutation(len(required))]
    state_names = [shuffled[0], "gripper_joint/position", *shuffled[1:4], "elbow_joint/temperature", *shuffled[4:]]
    command_names = [f"{robot.joint_names[i]}/effort" for i in rng.permutation(n)] + ["gripper_joint/effort"]
    reference_order = rng.permutation(n)
    t = np.arange(steps)[:, None] * 1e-3
    frequency, amplitude = rng.uniform(1, 3, n), rng.uniform(0.1, 0.5, n)
    q_ref = robot.sample_configuration(rng) + amplitude * np.sin(frequency * t)
    v_ref, a_ref = amplitude * frequency * np.cos(frequency * t), -amplitude * frequency**2 * np.sin(frequency * t)
    q, v = q_ref + rng.normal(0, 0.01, q_ref.shape), v_ref + rng.normal(0, 0.05, v_ref.shape)
    lines = [f"{len(names)} {' '.join(names)}" for names in (state_names, command_names,
                                                            [robot.joint_names[i] for i in reference_order])]
    lines.append(str(steps))
    for k in range(steps):
        measured = {f"{joint}/{kind}": values[k, i] for i, joint in enumerate(robot.joint_names)
                    for kind, values in (("position", q), ("velocity", v))}
        lines.append(" ".join(repr(float(measured.get(name, rng.normal()))) for name in state_names))
        lines.append(" ".join(repr(float(block[k, i])) for block in (q_ref, v_ref, a_ref) for i in reference_order))
    result = subprocess.run([str(program)], input="\n".join(lines), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    rows = [line.split(" ") for line in result.stdout.splitlines()]
    by_tag = {}
    for row in rows:
        by_tag.setdefault(row[0], []).append(row[1:])

    names = robot.joint_names
    assert [" ".join(r) for r in by_tag["joint"]] == [" ".join(r) for r in by_tag["c_joint"]] == list(names)
    assert " ".join(by_tag["drive"][0]) == 'latency_s = 0.002, encoder_bits = 16, velocity = "difference"'
    assert float(by_tag["period"][0][0]) == make_scenario(robot, "paper").dt
    status = {name: value for value, name, _ in INTERFACE_STATUS}
    assert by_tag["inactive"] == [[str(status["NOT_ACTIVE"]), *["777"] * len(command_names)]]  # no torque
    assert by_tag["activate"] == [["0"]]

    from fdo_pin.control.design import command_delay
    from fdo_pin.model.hardware import parse_hardware

    dt = make_scenario(robot, "paper").dt
    drive = parse_hardware({"latency_s": 0.002, "velocity": "difference", "encoder_bits": 16}, "drive")  # UR5_DRIVE
    controller = build_controller(robot, "fdo-ntsmc", command_delay=command_delay(robot, dt, drive))  # as codegen
    params = controller.layout.pack(controller_values(robot, controller, dt, hardware=drive))  # designed for the drive
    state = np.asarray(controller.initial(v[0], params)[0]).ravel()  # reset from the velocity measured at activation
    column = [names.index(name.split("/")[0]) for name in command_names[:-1]]
    for k, (code, *efforts) in enumerate(by_tag["step"]):
        tau, state, *_ = (np.asarray(x).ravel() for x in controller.step(q[k], v[k], q_ref[k], v_ref[k], a_ref[k],
                                                                           state, params))
        assert code == "0" and efforts[-1] == "777", k  # the other joint's effort is not written
        assert np.allclose([float(x) for x in efforts[:-1]], tau[column], rtol=1e-12, atol=1e-12), k
    assert np.abs(tau).max() > 1.0  # gravity on the shoulder: a real torque, N·m
    fault = by_tag["fault"][0]
    assert fault[0] == str(STATUS_BAD_INPUT) and [float(x) for x in fault[1:-1]] == [0.0] * n  # the safe zero

    expected = [(status["MISSING_INTERFACE"], state_names[0]), (status["DUPLICATE_INTERFACE"], state_names[0]),
                (status["MISSING_INTERFACE"], state_names[0]), (status["MISSING_INTERFACE"], command_names[0])]
    for (activated, active, failed, updated, *efforts), (code, name) in zip(by_tag["refused"], expected, strict=True):
        assert (int(activated), active, failed, int(updated)) == (code, "0", name, status["NOT_ACTIVE"])
        assert efforts == ["777"] * len(command_names)  # never a torque


@pytest.mark.parametrize("case", ["file_in_the_way", "not_empty", "parent_is_a_file", "not_writable", "bad_target",
                                  "drive_sized_for_another_arm"])
def test_bad_output_or_target_is_one_line_status_2_and_writes_nothing(tmp_path, capfd, case):
    out = tmp_path / "out"
    target = str(PAPER_URDF)
    options = []
    if case == "file_in_the_way":
        out.write_text("precious")
    elif case == "not_empty":
        out.mkdir()
        (out / "keep.txt").write_text("precious")
    elif case == "parent_is_a_file":
        (tmp_path / "plain.txt").write_text("x")
        out = tmp_path / "plain.txt" / "out"
    elif case == "not_writable":
        out = Path("/proc") / "fdo-pin-out"  # even root cannot create folders here
    elif case == "bad_target":
        target = str(tmp_path / "missing.urdf")
    else:  # three stiffnesses for the paper's two joints
        (tmp_path / "drive.toml").write_text("[hardware]\njoint_stiffness = [1e3, 2e3, 3e3]\n")
        options = ["--config", str(tmp_path / "drive.toml")]
    status = main(["codegen", target, "-o", str(out), *options])
    _, err = capfd.readouterr()
    assert status == 2 and len(err.strip().splitlines()) == 1 and err.startswith("fdo-pin: ")
    if case == "drive_sized_for_another_arm":
        assert "joint_stiffness has 3 values but the robot has 2 joints" in err and not out.exists()
    if case == "file_in_the_way":
        assert out.read_text() == "precious"
    if case == "not_empty":
        assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_force_writes_into_a_non_empty_folder(tmp_path, capfd):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["codegen", str(PAPER_URDF), "-o", str(out), "--force"]) == 0
    capfd.readouterr()
    assert (out / "keep.txt").read_text() == "mine" and (out / "Makefile").is_file()


SOFT_START_DRIVER = r"""
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>
#include "PREFIX_controller.hpp"

using Controller = fdo_pin::CLASS;

static void print_efforts(const char* tag, int status, const std::vector<double>& efforts) {
  std::printf("%s %d", tag, status);
  for (double effort : efforts) std::printf(" %.17g", effort);
  std::printf("\n");
}

int main() {
  std::size_t steps = 0;
  double duration = 0.0;
  std::cin >> steps >> duration;
  std::vector<double> states(2 * Controller::dof), efforts(Controller::dof, 777.0);
  std::vector<Controller::StateInterface> state_list;
  std::vector<Controller::CommandInterface> command_list;
  for (std::size_t i = 0; i < Controller::dof; ++i) {
    state_list.push_back({Controller::state_interfaces[2 * i], &states[2 * i]});
    state_list.push_back({Controller::state_interfaces[2 * i + 1], &states[2 * i + 1]});
    command_list.push_back({Controller::command_interfaces[i], &efforts[i]});
  }
  Controller controller;
  controller.on_configure();
  std::printf("refused %d %d %d %d\n", controller.soft_start(0.0), controller.soft_start(std::nan("")),
              controller.soft_start(INFINITY), controller.soft_start(1e-7));
  const double period = UPPER_DESIGN_CONTROL_PERIOD_S;
  Controller::Joints reference[3];
  for (std::size_t k = 0; k < steps; ++k) {
    std::string word;  // strtod reads "nan", operator>> does not
    std::cin >> word;
    const double time = std::strtod(word.c_str(), nullptr);
    for (double& value : states) std::cin >> value;
    for (auto& block : reference)
      for (double& value : block) std::cin >> value;
    if (!std::cin) return 4;
    if (k == 0) {
      std::printf("activate %d\n", controller.on_activate(state_list, command_list));
      std::printf("armed %d\n", controller.soft_start(duration));
    }
    controller.set_reference(reference[0], reference[1], reference[2]);
    print_efforts("step", controller.update(time, period), efforts);
  }
  // Mid-blend: deactivated, re-armed, deactivated again, activated: no blend is left over.
  controller.soft_start(duration);
  controller.on_deactivate();
  std::printf("activate %d\n", controller.on_activate(state_list, command_list));
  controller.set_reference(reference[0], reference[1], reference[2]);
  print_efforts("again", controller.update(100.0, period), efforts);
  return 0;
}
"""


def test_the_cxx_soft_start_blends_from_the_measured_state_as_the_simulator_does(ur5_made, tmp_path):
    """``soft_start(T)`` after activation: the efforts equal the CasADi step's on the reference plus
    :func:`fdo_pin.sim.trajectories.soft_start`'s offsets (from the state measured at the first
    update, time counted from it), the first at zero tracking error; a time not finite or earlier
    than the last holds the blend where it is; after T, and after a deactivation mid-blend, the
    task's own reference; a duration outside 1 µs to 10⁶ s is refused."""
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    from fdo_pin.control.design import command_delay
    from fdo_pin.model.hardware import parse_hardware
    from fdo_pin.sim.trajectories import soft_start

    robot = load_robot("ur5")
    program = ur5_program(SOFT_START_DRIVER, ur5_made, tmp_path / "soft")

    dt = make_scenario(robot, "paper").dt
    n, steps, duration, rng = robot.dof, 80, 0.05, np.random.default_rng(3)
    t = np.arange(steps)[:, None] * dt
    q_ref = robot.sample_configuration(rng) + 0.3 * np.sin(2.0 * t)  # the task starts 0.1-0.2 rad away
    v_ref, a_ref = np.repeat(0.6 * np.cos(2.0 * t), n, 1), np.repeat(-1.2 * np.sin(2.0 * t), n, 1)
    q = q_ref + rng.uniform(0.1, 0.2, n) + rng.normal(0, 1e-3, q_ref.shape)
    v = v_ref + rng.normal(0, 0.05, v_ref.shape)
    times = 10.0 + np.arange(steps) * dt  # the update times the driver is given: one NaN, one step back
    times[20], times[21] = np.nan, times[15]
    lines = [f"{steps} {duration!r}"]
    for k in range(steps):
        lines.append(" ".join(repr(float(x)) for x in [times[k], *np.column_stack([q[k], v[k]]).ravel()]))
        lines.append(" ".join(repr(float(x)) for block in (q_ref, v_ref, a_ref) for x in block[k]))
    result = subprocess.run([str(program)], input="\n".join(lines), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    by_tag = {}
    for row in (line.split(" ") for line in result.stdout.splitlines()):
        by_tag.setdefault(row[0], []).append(row[1:])
    assert by_tag["refused"] == [[str(STATUS_BAD_INPUT)] * 4]
    assert by_tag["activate"] == [["0"], ["0"]] and by_tag["armed"] == [["0"]]

    drive = parse_hardware({"latency_s": 0.002, "velocity": "difference", "encoder_bits": 16}, "drive")  # UR5_DRIVE
    controller = build_controller(robot, "fdo-ntsmc", command_delay=command_delay(robot, dt, drive))
    params = controller.layout.pack(controller_values(robot, controller, dt, hardware=drive))
    since_start = np.maximum.accumulate(np.nan_to_num(times - 10.0, nan=0.0))  # held at NaN, never back
    assert since_start[21] == since_start[20] == since_start[19] > 0
    offset_q, offset_v, offset_a = soft_start(since_start, q[0] - q_ref[0], v[0] - v_ref[0], duration)
    assert np.abs(offset_q[0]).min() > 0.09 and not offset_q[-1].any()  # a real blend, done by 80 ms
    state = np.asarray(controller.initial(v[0], params)[0]).ravel()
    for k, (code, *efforts) in enumerate(by_tag["step"]):
        tau, state, *_ = (np.asarray(x).ravel() for x in controller.step(
            q[k], v[k], q_ref[k] + offset_q[k], v_ref[k] + offset_v[k], a_ref[k] + offset_a[k], state, params))
        assert code == "0" and np.allclose([float(x) for x in efforts], tau, rtol=1e-12, atol=1e-12), k
        if k == 0:  # no tracking error on the first command
            at_rest = controller.step(q[0], v[0], q[0], v[0], a_ref[0], controller.initial(v[0], params)[0], params)[0]
            assert np.allclose(tau, np.asarray(at_rest).ravel(), rtol=1e-12, atol=1e-12)
    again = controller.step(q[-1], v[-1], q_ref[-1], v_ref[-1], a_ref[-1], controller.initial(v[-1], params)[0],
                            params)[0]  # re-activated: the observer reset, the task's reference, no offset
    code, *efforts = by_tag["again"][0]
    assert code == "0" and np.allclose([float(x) for x in efforts], np.asarray(again).ravel(), rtol=1e-12, atol=1e-12)
