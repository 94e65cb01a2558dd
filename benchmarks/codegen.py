"""Generated C: codegen and compile cost, code size, and ns per call against Pinocchio C++.

Run: ``python benchmarks/codegen.py [ROBOT ...]``. For each robot (default: paper arm, UR5, Panda,
serial chains of 12 and 24 joints; or the catalog robots named, ``fdo-pin robots``) this generates ``<robot>_dynamics.c`` (M, C, g, nle, ddq) and the FDO-NTSMC step
(``<robot>_fdo_ntsmc{,_step}.c``, default gains of the ``paper`` scenario), compiles each with
``cc`` and ``fdo_pin.deploy.codegen.C_FLAGS`` (``-std=c99 -O2 -fno-math-errno``, no ``-march=native``), links them into
``codegen_harness.c`` and times every function from C on 1000 random input sets (median over 9
repeats of ~50 ms each). Pinocchio's C++ (``pinocchio_bench.py``, ``-O3``, the wheel's library) is
timed in the same run on the same URDF. Both harnesses run 3 times, alternating, and each figure
is the median of the 3 runs' medians, which keeps a burst of other load on the 2 cores out of
the figures. Ratios are Pinocchio ns / generated ns: above 1, the generated code is faster. The
growth table (value against dof) is printed for the default robots only.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import benchmark_robots, print_table
from pinocchio_bench import pinocchio_cpp_timings

from fdo_pin.deploy.codegen import (
    C_FLAGS,
    c_identifier,
    controller_prefix,
    generate_controller,
    generate_dynamics,
)
from fdo_pin.deploy.compile import find_compiler
from fdo_pin.errors import FdoPinError
from fdo_pin.sim.runspec import RunSpec, resolve_run
from fdo_pin.sim.scenarios import make_scenario

HARNESS_SRC = Path(__file__).resolve().parent / "codegen_harness.c"
CONTROLLER = "fdo-ntsmc"
N_SETS = 1000
TARGET_SECONDS = 0.05  # per repeat and kernel
REPEATS = 9
RUNS = 3  # harness runs per robot; reported: the median over runs of each run's median
PIN_N_ITER = 20_000  # calls per repeat in the Pinocchio harness (1000 states cycled)
KERNELS = ("M", "C", "g", "nle", "ddq", "step")
SLOW_COMPILE_S = 120.0


def _lines(paths: list[Path]) -> int:
    return sum(len(path.read_text().splitlines()) for path in paths)


def _compile(compiler: str, source: Path, *extra: str) -> float:
    started = time.perf_counter()
    subprocess.run([compiler, *C_FLAGS, "-c", str(source), "-o", str(source.with_suffix(".o")), *extra], check=True)
    return time.perf_counter() - started


def _config_header(robot_id: str, prefix: str) -> str:
    upper = prefix.upper()
    return "\n".join([
        f'#include "{robot_id}_dynamics.h"',
        f'#include "{prefix}_step.h"',
        f"#define DYN(name) {robot_id}_##name",
        f"#define CTRL(name) {prefix}_##name",
        f"#define N {upper}_DOF",
        f"#define STATE_SIZE {upper}_STATE_SIZE",
        f"#define DIAG_SIZE {upper}_DIAGNOSTICS_SIZE",
        f"#define PARAMS {upper}_DEFAULT_PARAMS",
        "",
    ])


def _inputs(robot, rng: np.random.Generator) -> np.ndarray:
    """N_SETS sets of (q, v, tau, q_ref, v_ref, a_ref), stored variable-major for the harness."""
    n = robot.dof
    q = np.stack([robot.sample_configuration(rng) for _ in range(N_SETS)])
    v, tau, a_ref = (rng.uniform(-1.0, 1.0, (N_SETS, n)) for _ in range(3))
    q_ref = q + rng.normal(0.0, 0.05, (N_SETS, n))
    v_ref = v + rng.normal(0.0, 0.1, (N_SETS, n))
    return np.concatenate([x.ravel() for x in (q, v, tau, q_ref, v_ref, a_ref)])


def measure(name: str, robot, folder: Path, compiler: str) -> dict:
    """Generate, compile and time one robot; return every figure of the tables."""
    out = folder / name
    out.mkdir()
    robot_id = c_identifier(robot.name)
    prefix = controller_prefix(robot, CONTROLLER)

    started = time.perf_counter()
    dynamics, dyn_paths = generate_dynamics(robot, out)
    gen_dyn = time.perf_counter() - started
    started = time.perf_counter()
    scenario = make_scenario(robot, "paper")
    resolved = resolve_run(RunSpec(robot, CONTROLLER, hardware=robot.hardware), scenario.dt)
    controller = resolved.controller
    _, ctrl_paths = generate_controller(robot, controller, controller.layout.pack(resolved.values), out)
    gen_step = time.perf_counter() - started

    dyn_c = [p for p in dyn_paths if p.suffix == ".c"]
    step_c = [p for p in ctrl_paths if p.suffix == ".c"]
    cc_dyn = sum(_compile(compiler, p) for p in dyn_c)
    cc_step = sum(_compile(compiler, p) for p in step_c)
    (out / "harness_config.h").write_text(_config_header(robot_id, prefix))
    binary = out / "harness"
    subprocess.run([compiler, *C_FLAGS, f"-I{out}", str(HARNESS_SRC), *(str(p.with_suffix(".o")) for p in dyn_c + step_c),
                    "-o", str(binary), "-lm"], check=True)
    inputs = out / "inputs.bin"
    _inputs(robot, np.random.default_rng(0)).tofile(inputs)

    runs, notes = [], {}
    for _ in range(RUNS):  # alternate the two harnesses so a burst of other load hits both alike
        proc = subprocess.run([str(binary), str(inputs), str(N_SETS), str(TARGET_SECONDS), str(REPEATS)],
                              capture_output=True, text=True, check=True)
        generated = {}
        for line in proc.stdout.splitlines():
            parts = line.lstrip("# ").split()
            (notes if line.startswith("#") else generated)[parts[0]] = float(parts[1])
        runs.append((generated, pinocchio_cpp_timings(robot.urdf_path, list(robot.locked), n_iter=PIN_N_ITER)))
    generated = {k: statistics.median(g[k] for g, _ in runs) for k in KERNELS}
    pin_ns = {k: statistics.median(p[k] for _, p in runs) for k in runs[0][1]}

    instructions = dynamics.instruction_counts()
    instructions["step"] = controller.step.n_instructions()
    return {
        "name": name, "dof": robot.dof, "gen_dyn": gen_dyn, "gen_step": gen_step,
        "lines_dyn": _lines(dyn_c), "lines_step": _lines(step_c), "cc_dyn": cc_dyn, "cc_step": cc_step,
        "instructions": instructions, "ddq_method": dynamics.forward_dynamics_method,
        "generated": generated, "pin": pin_ns, "nonfinite": int(notes["nonfinite_step"]),
        "state_size": controller.state_size,
    }


def exponent(dofs: list[int], values: list[float]) -> float:
    """Least-squares slope of log(value) against log(dof)."""
    return float(np.polyfit(np.log(dofs), np.log(values), 1)[0])


def main(names: list[str]) -> None:
    compiler = find_compiler()
    script_started = time.perf_counter()
    load_before = f"{os.getloadavg()[0]:.2f}"
    results = []
    robots = benchmark_robots(names, chain_dofs=()) if names else benchmark_robots()
    with tempfile.TemporaryDirectory(prefix="fdo-pin-codegen-bench-") as tmp:
        for name, robot in robots.items():
            results.append(measure(name, robot, Path(tmp), compiler))

    print(f"## Code generation and compilation ({CONTROLLER} step; cc {' '.join(C_FLAGS)}; times in s)")
    rows = []
    for r in results:
        rows.append({
            "robot": r["name"], "dof": r["dof"],
            "codegen dyn s": r["gen_dyn"], "codegen step s": r["gen_step"],
            "C lines dyn": r["lines_dyn"], "C lines step": r["lines_step"],
            "compile dyn s": r["cc_dyn"], "compile step s": r["cc_step"],
            "instr M/C/g/nle/ddq": "/".join(str(r["instructions"][k]) for k in ("M", "C", "g", "nle", "ddq")),
            "instr step": r["instructions"]["step"], "ddq via": r["ddq_method"],
        })
    print_table(rows)
    slow = [r["name"] for r in results if r["cc_dyn"] + r["cc_step"] > SLOW_COMPILE_S]
    if slow:
        print(f"\ncompile time above {SLOW_COMPILE_S:.0f} s for: {', '.join(slow)}")

    print(f"\n## ns per call from C: generated (cc -O2) vs Pinocchio C++ (-O3); median over {RUNS} runs of the median "
          f"of {REPEATS} repeats; {N_SETS} random input sets; load average {load_before} before, "
          f"{os.getloadavg()[0]:.2f} after")
    rows = []
    for r in results:
        g, p = r["generated"], r["pin"]
        rows.append({
            "robot": r["name"], "dof": r["dof"],
            "M": g["M"], "crba": p["crba"], "C": g["C"], "coriolis": p["coriolis_matrix"],
            "g": g["g"], "gravity": p["gravity"], "nle": g["nle"], "pin nle": p["nle"],
            "ddq": g["ddq"], "aba": p["aba"],
            "FDO-NTSMC step": g["step"], "crba+nle": p["crba"] + p["nle"],
        })
    print_table(rows, "{:.1f}")

    print("\n## Ratios: Pinocchio ns / generated ns (> 1: generated is faster)")
    rows = []
    for r in results:
        g, p = r["generated"], r["pin"]
        rows.append({
            "robot": r["name"], "dof": r["dof"],
            "crba / M": p["crba"] / g["M"], "coriolis / C": p["coriolis_matrix"] / g["C"],
            "gravity / g": p["gravity"] / g["g"], "nle / nle": p["nle"] / g["nle"], "aba / ddq": p["aba"] / g["ddq"],
            "(crba+nle) / step": (p["crba"] + p["nle"]) / g["step"],
        })
    print_table(rows)

    if not names:
        growth(results)

    bad = [f"{r['name']} ({r['nonfinite']}/{N_SETS})" for r in results if r["nonfinite"]]
    if bad:
        print(f"\nnon-finite FDO-NTSMC torque on some random input sets: {', '.join(bad)}")
    print(f"\ntotal run time {time.perf_counter() - script_started:.0f} s")


def growth(results: list[dict]) -> None:
    """The growth table: each quantity per robot and its fitted exponent against dof."""
    dofs = [r["dof"] for r in results]
    print(f"\n## Growth from {dofs[0]} to {dofs[-1]} DOF: value per robot and the fitted exponent b of "
          "value ∝ dof^b (least squares of log value vs log dof over the 5 robots)")
    quantities = {
        "instructions M": [r["instructions"]["M"] for r in results],
        "instructions C": [r["instructions"]["C"] for r in results],
        "instructions ddq": [r["instructions"]["ddq"] for r in results],
        "instructions step": [r["instructions"]["step"] for r in results],
        "C lines dynamics": [r["lines_dyn"] for r in results],
        "C lines step": [r["lines_step"] for r in results],
        "compile s dynamics": [r["cc_dyn"] for r in results],
        "compile s step": [r["cc_step"] for r in results],
        "generated M ns": [r["generated"]["M"] for r in results],
        "generated C ns": [r["generated"]["C"] for r in results],
        "generated ddq ns": [r["generated"]["ddq"] for r in results],
        "generated step ns": [r["generated"]["step"] for r in results],
        "Pinocchio crba ns": [r["pin"]["crba"] for r in results],
        "Pinocchio crba+nle ns": [r["pin"]["crba"] + r["pin"]["nle"] for r in results],
    }
    rows = []
    for label, values in quantities.items():
        row: dict[str, object] = {"quantity": label}
        for r, value in zip(results, values):
            row[f"{r['name']} ({r['dof']})"] = f"{value:.3g}" if isinstance(value, float) else str(value)
        row["exponent"] = f"{exponent(dofs, values):.2f}"
        row["exponent 6-24"] = f"{exponent(dofs[1:], values[1:]):.2f}"
        rows.append(row)
    print_table(rows)
    print(f"exponent: all 5 robots; exponent 6-24: without the paper arm, whose {CONTROLLER} step uses the "
          "full-state rule base (81 rules) where the others use the per-joint one, so the step's size and time "
          "do not grow monotonically from 2 DOF")


if __name__ == "__main__":
    try:
        main(sys.argv[1:])
    except FdoPinError as error:  # an unknown robot name: one line, as fdo-pin says it
        print(f"codegen.py: {error}", file=sys.stderr)
        sys.exit(2)
