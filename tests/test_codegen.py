"""Generated C: compiles with -Werror, equals CasADi and Pinocchio, allocates nothing, is UB-free."""

from __future__ import annotations

import ctypes
import re
import subprocess

import numpy as np
import pinocchio as pin
import pytest

from fdo_pin.codegen import C_FLAGS, controller_prefix, generate_controller, generate_dynamics
from fdo_pin.compile import LibraryFunction, compile_sources, find_compiler
from fdo_pin.controllers import build_controller
from fdo_pin.gains import controller_values
from fdo_pin.robot import load_robot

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
    for path in paths:
        text = path.read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), path.name
    for path in (p for p in paths if p.suffix == ".c"):
        subprocess.run([find_compiler(), *C_FLAGS, "-c", str(path), "-o", str(folder / (path.stem + ".o"))],
                       check=True, capture_output=True)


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
    subprocess.run([find_compiler(), *C_FLAGS, "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                    str(harness), *sources, "-o", str(binary), "-lm"], check=True, capture_output=True)
    result = subprocess.run([str(binary)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "runtime error" not in result.stderr and "AddressSanitizer" not in result.stderr
