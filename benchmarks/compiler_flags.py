"""Which C flags the native closed loop is compiled with: per-period cost under other flags than the default.

Run: ``python benchmarks/compiler_flags.py [ROBOT ...] [--rounds R]`` (default UR5, Panda and the paper
arm, ``stress``, 15 rounds). Each flag set builds its own native library (in a temporary cache, so the
user's is untouched); each round runs every flag set once, interleaved, so the machine's drift hits
them alike. Printed per robot and flag set: the median µs per control period, the median per-round
ratio to the default (``fdo_pin.deploy.codegen.C_FLAGS``), and whether every recorded sample (q, q̇,
τ, T_d) is bit-identical to the default's. ``-march=native`` builds for this machine's CPU only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile

import numpy as np
from common import print_table

import fdo_pin.deploy.compile as compile_module
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.deploy.codegen import C_FLAGS, controller_prefix
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.simulate import MemorySink, simulate

OPTIMIZATION = ("-O2",)
VARIANTS = {  # name: what replaces -O2 in the default flags
    "-O2 (default)": OPTIMIZATION,
    "-O3": ("-O3",),
    "-O2 -march=native": ("-O2", "-march=native"),
    "-O3 -march=native": ("-O3", "-march=native"),
}


def flags_with(optimization: tuple[str, ...]) -> tuple[str, ...]:
    """The default flags with ``-O2`` replaced by ``optimization``."""
    index = C_FLAGS.index(OPTIMIZATION[0])
    return C_FLAGS[:index] + optimization + C_FLAGS[index + 1 :]


def one_run(robot, controller, scenario) -> tuple[float, np.ndarray]:
    """``(µs per period, the recorded q, q̇, τ, T_d side by side)`` of one native run."""
    memory = MemorySink(scenario.steps + 1, robot.dof)
    wall = simulate(robot, controller, controller_values(robot, controller, scenario.dt), scenario, [memory],
                    backend="compiled", plant="native")
    record = np.hstack([memory.signals[name] for name in ("q", "v", "tau", "td")])
    return wall / scenario.steps * 1e6, record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="*", default=["ur5", "panda", "paper_2dof"])
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="fdo-pin-flags-")  # read at each build
    rows = []
    for name in args.robots:
        robot = load_robot(name)
        scenario = make_scenario(robot, "stress")
        controllers = {}
        for variant, optimization in VARIANTS.items():  # one library per flag set: the loop keys it on the flags
            compile_module.C_FLAGS = flags_with(optimization)
            controllers[variant] = build_controller(robot, "fdo-ntsmc",
                                                    function_name=controller_prefix(robot, "fdo-ntsmc"))
            one_run(robot, controllers[variant], scenario)  # compile and load, untimed
        compile_module.C_FLAGS = C_FLAGS
        times = {variant: [] for variant in VARIANTS}
        records = {}
        for _ in range(args.rounds):
            for variant, controller in controllers.items():
                period_us, records[variant] = one_run(robot, controller, scenario)
                times[variant].append(period_us)
        default = next(iter(VARIANTS))
        for variant in VARIANTS:
            ratios = [t / d for t, d in zip(times[variant], times[default])]
            rows.append({"robot": robot.name, "flags": variant, "µs/period": f"{statistics.median(times[variant]):.2f}",
                         "ratio to default": f"{statistics.median(ratios):.3f}",
                         "ratio range": f"{min(ratios):.2f}–{max(ratios):.2f}",
                         "bit-identical": "yes" if np.array_equal(records[variant], records[default], equal_nan=True)
                         else "no"})
    print(f"## Native closed loop (fdo-ntsmc, stress) per flag set; {args.rounds} interleaved rounds; "
          f"load average {os.getloadavg()[0]:.2f}")
    print_table(rows)


if __name__ == "__main__":
    main()
