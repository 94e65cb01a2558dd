"""Generated C: compiles with -Werror, equals CasADi and Pinocchio, allocates nothing, is UB-free."""

from __future__ import annotations

import ctypes
import re
import subprocess

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from conftest import needs_c_compiler

from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.deploy.codegen import (
    C_FLAGS,
    controller_prefix,
    generate_controller,
    generate_dynamics,
    write_casadi,
)
from fdo_pin.deploy.compile import LibraryFunction, compile_sources, find_compiler
from fdo_pin.model.robot import load_robot

pytestmark = needs_c_compiler

ROBOTS = ["paper_2dof", "ur5", "panda"]


@pytest.fixture(scope="module", params=ROBOTS)
def generated(request, tmp_path_factory):
    robot = load_robot(request.param)
    folder = tmp_path_factory.mktemp(request.param)
    dynamics, paths = generate_dynamics(robot, folder)
    controller = build_controller(robot, "fdo-ntsmc", function_name=controller_prefix(robot, "fdo-ntsmc"))
    values = controller_values(robot, controller, 1e-3)
    _, controller_paths = generate_controller(robot, controller, controller.layout.pack(values), folder)
    paths += controller_paths
    library = folder / "libgenerated.so"
    compile_sources(find_compiler(), [p for p in paths if p.suffix == ".c"], library, shared=True)
    return robot, dynamics, controller, values, folder, paths, ctypes.CDLL(str(library))


def test_sources_compile_with_werror_and_contain_no_heap_allocation(generated):
    _, _, _, _, folder, paths, _ = generated
    # the fixture compiled every .c with C_FLAGS (compile_sources raises on a warning under -Werror)
    assert "-Werror" in C_FLAGS and (folder / "libgenerated.so").is_file()
    for path in paths:
        text = path.read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), path.name


def test_generated_dynamics_equal_casadi_and_pinocchio(generated):
    robot, dynamics, _, _, _, _, library = generated
    compiled = {name: LibraryFunction(library, f) for name, f in dynamics.functions().items() if name != "rnea"}
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(4)
    for _ in range(20):
        q, v, tau = robot.sample_configuration(rng), rng.normal(size=robot.dof), rng.normal(size=robot.dof)
        mass_matrix = pin.crba(model, data, q)
        pinocchio = {
            "M": np.triu(mass_matrix) + np.triu(mass_matrix, 1).T, "C": pin.computeCoriolisMatrix(model, data, q, v),
            "g": pin.computeGeneralizedGravity(model, data, q), "nle": pin.nonLinearEffects(model, data, q, v),
            "ddq": pin.aba(model, data, q, v, tau),
        }
        inputs = {"M": (q,), "C": (q, v), "g": (q,), "nle": (q, v), "ddq": (q, v, tau)}
        for name, function in compiled.items():
            ours = function(*inputs[name])[0]
            python = np.array(getattr(dynamics, name)(*inputs[name]))
            reference = np.asarray(pinocchio[name]).reshape(python.shape)
            assert np.max(np.abs(ours.reshape(python.shape) - python)) <= 1e-12 * max(1, np.abs(python).max()), name
            assert np.linalg.norm(ours.reshape(python.shape) - reference) <= 1e-9 * max(1, np.linalg.norm(reference))


def test_generated_step_equals_the_casadi_step(generated):
    robot, _, controller, values, _, _, library = generated
    step = LibraryFunction(library, controller.step)
    params = controller.layout.pack(values)
    rng = np.random.default_rng(8)
    for _ in range(20):
        q, v = robot.sample_configuration(rng), rng.normal(size=robot.dof)
        refs = [q + rng.normal(0, 0.05, robot.dof), v + rng.normal(0, 0.05, robot.dof), rng.normal(size=robot.dof)]
        state = rng.normal(0, 1, controller.state_size)
        ours = step(q, v, *refs, state, params)
        python = [np.array(x).ravel() for x in controller.step(q, v, *refs, state, params)]
        for a, b in zip(ours, python):
            assert np.allclose(a.ravel(), b, rtol=1e-12, atol=1e-12, equal_nan=True)


HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "%(prefix)s_step.h"
static unsigned long long state = 88172645463325252ULL;
static double uniform(void) { state ^= state << 13; state ^= state >> 7; state ^= state << 17;
  return (double)(state >> 11) / 9007199254740992.0; }
static double sample(int k) {
  static const double extremes[] = {0.0, -0.0, 1e-300, -1e-300, 1e6, -1e6, 1e300, -1e300, 3.0, -3.0};
  return k %% 7 == 0 ? extremes[(int)(uniform() * 10) %% 10] : (uniform() * 2 - 1) * 5;
}
int main(void) {
  static double in[5][%(PREFIX)s_DOF], st[%(PREFIX)s_STATE_SIZE + 1], out[%(PREFIX)s_STATE_SIZE + 1];
  static double tau[%(PREFIX)s_DOF], diagnostics[%(PREFIX)s_DIAGNOSTICS_SIZE];
  static const double params[%(PREFIX)s_PARAM_SIZE] = %(PREFIX)s_DEFAULT_PARAMS;
  %(prefix)s_workspace work;
  double checksum = 0;
  for (int k = 0; k < 10000; ++k) {
    for (int i = 0; i < 5; ++i) for (int j = 0; j < %(PREFIX)s_DOF; ++j) in[i][j] = sample(k + i + j);
    for (int j = 0; j < %(PREFIX)s_STATE_SIZE; ++j) st[j] = sample(k + j);
    const int status = %(prefix)s_step(in[0], in[1], in[2], in[3], in[4], st, params, tau, out, diagnostics, &work);
    if (status < 0 || status > 2) return 1;
    for (int j = 0; j < %(PREFIX)s_DOF; ++j) {
      if (!isfinite(tau[j]) || (status != 0 && tau[j] != 0.0)) return 2;  /* never a non-finite torque */
      checksum += tau[j];
    }
  }
  printf("%%g\n", checksum);
  return 0;
}
"""


def test_step_is_clean_under_address_and_undefined_sanitizers(generated):
    robot, _, controller, _, folder, paths, _ = generated
    prefix = controller.step.name()
    harness = folder / "sanitize.c"
    harness.write_text(HARNESS % {"prefix": prefix, "PREFIX": prefix.upper()})
    binary = folder / "sanitize"
    sources = [str(p) for p in paths if p.suffix == ".c" and p.name.startswith(prefix)]
    # -O0 (as tests/test_fuzz.py): every access stays instrumented; the shipped -O2 build is the fixture's
    subprocess.run([find_compiler(), *C_FLAGS, "-O0", "-g", "-fsanitize=address,undefined",
                    "-fno-sanitize-recover=all", str(harness), *sources, "-o", str(binary), "-lm"], check=True,
                   capture_output=True)
    result = subprocess.run([str(binary)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "runtime error" not in result.stderr and "AddressSanitizer" not in result.stderr


FAULT_HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
%(includes)s

/* For one controller: a valid call, then NaN, +Inf, -Inf and a subnormal in every input slot. */
#define CHECK_CONTROLLER(P, PREFIX)                                                               \
  {                                                                                               \
    static double in[6][PREFIX##_STATE_SIZE + PREFIX##_DOF + 1], tau[PREFIX##_DOF];               \
    static double next[PREFIX##_STATE_SIZE + 1], diagnostics[PREFIX##_DIAGNOSTICS_SIZE];          \
    static double params[PREFIX##_PARAM_SIZE] = PREFIX##_DEFAULT_PARAMS;                          \
    static P##_workspace work;                                                                    \
    const double bad[4] = {NAN, INFINITY, -INFINITY, 4.9e-324};                                   \
    const int sizes[6] = {PREFIX##_DOF, PREFIX##_DOF, PREFIX##_DOF, PREFIX##_DOF, PREFIX##_DOF,   \
                          PREFIX##_STATE_SIZE};                                                   \
    for (int slot = -1; slot < 7; ++slot) {                                                       \
      for (int b = 0; b < (slot < 0 ? 1 : 4); ++b) {                                              \
        for (int i = 0; i < 6; ++i) for (int j = 0; j < sizes[i]; ++j) in[i][j] = 0.1 * (j + 1);  \
        P##_initial_state_from(in[1], params, in[5], &work);                                      \
        double saved = 0;                                                                         \
        if (slot >= 0 && slot < 6 && sizes[slot] > 0) in[slot][sizes[slot] - 1] = bad[b];         \
        if (slot == 6) { saved = params[PREFIX##_PARAM_SIZE - 1]; params[PREFIX##_PARAM_SIZE - 1] = bad[b]; } \
        int status = P##_step(in[0], in[1], in[2], in[3], in[4], in[5], params, tau, next,        \
                              diagnostics, &work);                                                \
        if (slot == 6) params[PREFIX##_PARAM_SIZE - 1] = saved;                                   \
        int zero = 1, finite = 1, kept = memcmp(in[5], next, sizeof(double) * sizes[5]) == 0;     \
        for (int j = 0; j < PREFIX##_DOF; ++j) { zero &= tau[j] == 0.0; finite &= isfinite(tau[j]); } \
        printf("%%s %%d %%d %%d %%d %%d %%d\n", #P, slot, b, status, zero, finite, kept);          \
      }                                                                                           \
    }                                                                                             \
  }

int main(void) {
%(checks)s
  return 0;
}
"""


def test_every_generated_step_returns_the_fault_status_and_zero_torque_for_non_finite_input(tmp_path):
    """NaN or ±Inf in q, q̇, a reference or the state, or a NaN parameter, gives status 1,
    τ = 0 and state_next = state, for every controller in C; a subnormal is a valid input (status 0,
    finite τ); an infinite or degenerate parameter never gives a non-finite τ (a fault gives zero)."""
    from fdo_pin.control.controllers import REGISTRY
    from fdo_pin.deploy.bundle import write_deployment

    robot = load_robot("paper_2dof")
    written = write_deployment(robot, list(REGISTRY), tmp_path / "out")
    prefixes = [controller_prefix(robot, name) for name in REGISTRY]
    harness = tmp_path / "faults.c"
    harness.write_text(FAULT_HARNESS % {
        "includes": "\n".join(f'#include "{p}_step.h"' for p in prefixes),
        "checks": "\n".join(f"  CHECK_CONTROLLER({p}, {p.upper()})" for p in prefixes),
    })
    sources = [str(p) for p in written if p.suffix == ".c" and p.name != "closed_loop.c" and "dynamics" not in p.name]
    binary = tmp_path / "faults"
    subprocess.run([find_compiler(), *C_FLAGS, f"-I{tmp_path / 'out'}", str(harness), *sources, "-o", str(binary),
                    "-lm"], check=True, capture_output=True)
    rows = [line.split() for line in subprocess.run([str(binary)], capture_output=True, text=True,
                                                    check=True).stdout.splitlines()]
    assert {row[0] for row in rows} == set(prefixes)
    for prefix, slot, bad, status, zero, finite, kept in rows:
        assert finite == "1" and (status == "0" or zero == "1"), (prefix, slot, bad)  # never a bad torque
        if slot == "6" and bad != "0":
            continue  # an infinite (unlimited effort) or degenerate parameter: only the line above holds
        if slot == "-1" or bad == "3":  # valid input, or a subnormal: a normal step
            assert (status, finite) == ("0", "1"), (prefix, slot, bad)
        elif slot == "5" and prefix.endswith(("_ntsmc", "_pd", "computed_torque")) and "fdo" not in prefix \
                and "ndo" not in prefix:
            continue  # no observer: the state vector is empty, nothing to corrupt
        else:
            assert (status, zero, finite, kept) == ("1", "1", "1", "1"), (prefix, slot, bad)


def test_every_header_states_each_parameter_state_block_and_signal_with_its_unit(tmp_path):
    """The generated API header is the C user's documentation: every parameter, state block and
    diagnostic appears at its offset with its unit (the FDO's η is 1/s², eq. 12)."""
    from fdo_pin.control.controllers import REGISTRY
    from fdo_pin.deploy.bundle import write_deployment

    robot = load_robot("paper_2dof")
    write_deployment(robot, list(REGISTRY), tmp_path / "out")
    for name in REGISTRY:
        controller = build_controller(robot, name, function_name=controller_prefix(robot, name))
        prefix = controller.step.name().upper()
        header = (tmp_path / "out" / f"{controller.step.name()}_step.h").read_text()
        for parameter in controller.layout.parameters:
            part = controller.layout.offsets()[parameter.name]
            line = (f"#define {prefix}_PARAM_{parameter.name.upper()} {part.start}  "
                    f"/* [{part.stop - part.start}] {parameter.unit}: {parameter.doc}; {parameter.range_text()} */")
            assert line in header, line
        for index, signal in enumerate(controller.diagnostics):
            line = f"#define {prefix}_DIAGNOSTICS_{signal.name.upper()} {index * 2}  /* [2] {signal.unit}: {signal.doc} */"
            assert line in header, line
        for block in controller.observer.state_blocks() if controller.observer else ():
            assert f"{prefix}_STATE_{block.name.upper()} " in header and block.unit in header
    fdo = (tmp_path / "out" / "paper_2dof_fdo_ntsmc_step.h").read_text()
    assert "PARAM_ETA 27  /* [2] 1/s²: adaptation gain η of eq. 12; 0 < eta ≤ 4e+12 1/s² */" in fdo  # after 27 values


def test_every_argument_of_the_step_has_its_unit_on_this_robots_joints(write_urdf, tmp_path):
    """Per argument, the unit the robot's joints give it: rad on revolute and continuous joints, m on a
    prismatic one (the tree's left_slide), and the same for velocities, accelerations and torques."""
    from conftest import tree_urdf

    robot = load_robot(write_urdf(tree_urdf()))
    controller = build_controller(robot, "pd", function_name=controller_prefix(robot, "pd"))
    generate_controller(robot, controller, np.zeros(controller.layout.size), tmp_path)
    prefix = controller.step.name()
    header = (tmp_path / f"{prefix}_step.h").read_text()
    for line in (" *   q           in  [5] rad (m on prismatic joint left_slide): measured joint position",
                 " *   v           in  [5] rad/s (m/s on prismatic joint left_slide): measured joint velocity",
                 " *   a_ref       in  [5] rad/s² (m/s² on prismatic joint left_slide): reference acceleration",
                 " *   tau         out [5] N·m (N on prismatic joint left_slide): torque to apply, held until the next "
                 "step, within effort_limit",
                 f" *   params      in  [{prefix.upper()}_PARAM_SIZE] gains: offsets and units under Parameter vector"):
        assert line in header.splitlines(), line
    assert "no design is recorded" in header and "DESIGN_DRIVE" not in header  # none claimed without one


NAMES_HARNESS = r"""
#include <stdio.h>
#include "%(prefix)s_step.h"
static const char *const state_interfaces[] = %(PREFIX)s_STATE_INTERFACES;
static void hex(const char* text) { for (; *text; ++text) printf("%%02x", (unsigned char)*text); printf("\n"); }
int main(void) {
  for (int i = 0; i < %(PREFIX)s_DOF; ++i) hex(%(prefix)s_joint_names[i]);
  for (int i = 0; i < 2 * %(PREFIX)s_DOF; ++i) hex(state_interfaces[i]);
  hex(%(PREFIX)s_DESIGN_ROBOT);
  hex(%(PREFIX)s_DESIGN_DRIVE);
  return 0;
}
"""


def test_joint_names_and_the_drive_reach_c_byte_for_byte_whatever_the_urdf_holds(write_urdf, tmp_path, capfd):
    """Joint names with a quote, a backslash, a trigraph, ``*/`` and UTF-8 come back from the compiled
    ``<prefix>_joint_names`` (and the interface names) as the URDF's bytes; an empty [hardware] is
    the "ideal drive" line."""
    from conftest import joint, link, robot_xml

    from fdo_pin.cli import main

    names = ['sh&quot;oulder', "el\\bow", "wr??/ist", "ré*/x"]  # XML text; the joints' names unescape &quot;
    text = robot_xml(*(part for i, name in enumerate(names) for part in (
        joint(name, "base" if i == 0 else f"l{i}", f"l{i + 1}"), link(f"l{i + 1}"))))
    urdf = write_urdf(text.replace('robot name="test"', 'robot name="arm ??/ \\ &quot;x&quot;"'))
    robot = load_robot(urdf)
    assert robot.joint_names == ('sh"oulder', "el\\bow", "wr??/ist", "ré*/x")
    out = tmp_path / "out"
    assert main(["codegen", str(urdf), "-o", str(out), "--controller", "pd"]) == 0
    capfd.readouterr()
    prefix = controller_prefix(robot, "pd")
    header = (out / f"{prefix}_step.h").read_text()
    assert f'#define {prefix.upper()}_DESIGN_DRIVE "ideal drive"' in header
    assert " *   drive:           ideal drive" in header
    harness, binary = tmp_path / "names.c", tmp_path / "names"
    harness.write_text(NAMES_HARNESS % {"prefix": prefix, "PREFIX": prefix.upper()})
    subprocess.run([find_compiler(), *C_FLAGS, f"-I{out}", str(harness), str(out / f"{prefix}_step.c"),
                    str(out / f"{prefix}.c"), "-o", str(binary), "-lm"], check=True, capture_output=True)
    printed = [bytes.fromhex(line).decode("utf-8") for line in subprocess.run(
        [str(binary)], capture_output=True, text=True, check=True).stdout.splitlines()]
    interfaces = [f"{name}/{kind}" for name in robot.joint_names for kind in ("position", "velocity")]
    assert printed == [*robot.joint_names, *interfaces, robot.name, "ideal drive"]


def test_fmin_fmax_sign_and_exp_in_c_equal_casadi_bit_for_bit_nan_and_signed_zero_included(tmp_path):
    # write_casadi replaces CasADi's fmin, fmax and sign helpers and routes exp past exp(0); the C
    # must give what CasADi's own evaluation (the C library's fmin, fmax, exp) gives on every pair.
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    function = ca.Function("helpers", [x, y], [ca.vertcat(ca.fmin(x, y), ca.fmax(x, y), ca.sign(x), ca.exp(x - y))])
    source = write_casadi([function], "helpers", tmp_path)[0]
    text = source.read_text()
    assert "fdo_pin_exp(" in text and "return fmin(" not in text and "return fmax(" not in text
    library = tmp_path / "libhelpers.so"
    compile_sources(find_compiler(), [source], library, shared=True)
    compiled = LibraryFunction(ctypes.CDLL(str(library)), function)
    specials = [0.0, -0.0, 1.5, -2.0, 1e-310, -1e300, np.inf, -np.inf, np.nan]
    for a in specials:
        for b in specials:
            ours, casadi = compiled(a, b)[0].reshape(-1), np.array(function(a, b)).reshape(-1)
            number = ~np.isnan(casadi)
            assert np.array_equal(np.isnan(ours), ~number), (a, b, ours, casadi)
            assert np.array_equal(ours[number], casadi[number]), (a, b, ours, casadi)
            assert np.array_equal(np.signbit(ours[number]), np.signbit(casadi[number])), (a, b, ours, casadi)


def test_the_status_tests_of_finiteness_and_bounds_survive_into_c(tmp_path):
    # CasADi folds a direct NaN test (x == x) away; all_finite's and all_within's forms must reach the
    # compiled C and give what numpy says, huge finite entries of both signs and Inf of both signs included.
    from fdo_pin.control.controllers.base import all_finite, all_within

    x = ca.SX.sym("x", 3)
    function = ca.Function("checks", [x], [ca.vertcat(all_finite(x), all_within(x, 2.0))])
    source = write_casadi([function], "checks", tmp_path)[0]
    library = tmp_path / "libchecks.so"
    compile_sources(find_compiler(), [source], library, shared=True)
    compiled = LibraryFunction(ctypes.CDLL(str(library)), function)
    cases = [[1e308, 1e308, -1e308], [-1e308, -1e308, -1e308], [1e-320, 0.0, -5.0], [2.0, -2.0, 0.0],
             [np.nan, 0.0, 1.0], [np.inf, -np.inf, 0.0], [0.0, -np.inf, 1.0], [np.inf, 1.0, 1.0], [2.0 + 1e-15, 0.0, 0.0]]
    for case in cases:
        expected = [float(np.all(np.isfinite(case))), float(np.all(np.abs(case) <= 2.0))]
        assert compiled(case)[0].ravel().tolist() == expected == np.asarray(function(case)).ravel().tolist(), case


def test_the_saturation_clips_exactly_and_keeps_a_nan_in_c(tmp_path):
    # C's fmin/fmax return the other argument for a NaN, so a clip built from them would turn a NaN into
    # a limit (a finite torque the status never sees); saturate keeps it NaN and clips like numpy.
    from fdo_pin.control.controllers.base import saturate

    x, limit = ca.SX.sym("x", 6), ca.SX.sym("limit", 6)
    function = ca.Function("clip", [x, limit], [saturate(x, limit)])
    source = write_casadi([function], "clip", tmp_path)[0]
    library = tmp_path / "libclip.so"
    compile_sources(find_compiler(), [source], library, shared=True)
    compiled = LibraryFunction(ctypes.CDLL(str(library)), function)
    values = [np.nan, 50.0, -50.0, 3.0, np.nextafter(40.0, np.inf), -0.0]
    for bound in (40.0, np.inf):
        limits = np.full(6, bound)
        expected = np.clip(values, -limits, limits)  # numpy keeps the NaN
        for ours in (compiled(values, limits)[0].ravel(), np.asarray(function(values, limits)).ravel()):
            assert np.array_equal(np.isnan(ours), np.isnan(expected)), (bound, ours)
            assert np.array_equal(ours[1:], expected[1:]), (bound, ours)  # −0 may come out +0: the same torque
