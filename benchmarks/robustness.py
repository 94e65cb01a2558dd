"""Robustness of the default controller on every arm: the four scenarios and the whole check battery.

Run: ``python benchmarks/robustness.py [ROBOT ...]`` (default: every robot of ``fdo-pin robots``).
Native plant, default gains, fdo-ntsmc. Prints three tables:

1. every (robot, scenario) of {paper, paper-mismatch, stress, hold}: fdo-ntsmc's worst-joint
   max |e| after 1 s against the 5 mrad goal, and its worst-joint RMS beside NTSMC's (the same
   law without the observer), so the observer's effect shows on every cell;
2. the battery of ``fdo-pin check`` (fdo_pin.campaigns.check) per robot: tasks passed and the task closest
   to its tolerance (max |e| after 1 s over the tolerance);
3. the wall time of the whole benchmark.
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np
from common import print_table

from fdo_pin.campaigns.check import TASKS, run_battery
from fdo_pin.experiment import run
from fdo_pin.model.catalog import CATALOG
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario

SCENARIOS = ("paper", "paper-mismatch", "stress", "hold")
GOAL_RAD = 5e-3


def main(names: list[str]) -> None:
    warnings.simplefilter("ignore")  # the paper arm's 4 ms note; the figures say what matters
    started = time.perf_counter()
    cells, battery = [], []
    for name in names:
        robot = load_robot(name)

        def runner(robot, controller, scenario):  # each controller built once per robot (fdo_pin.sim.runspec)
            return run(robot, controller, scenario, plant="native")

        for scenario_name in SCENARIOS:
            scenario = make_scenario(robot, scenario_name)
            fdo, plain = (runner(robot, c, scenario).summary for c in ("fdo-ntsmc", "ntsmc"))
            worst = max(fdo["max_abs_error_after_1s"])
            cells.append({"robot": name, "scenario": scenario_name, "max|e| >1s rad": f"{worst:.2e}",
                          "holds": "yes" if worst <= GOAL_RAD else "NO",
                          "fdo-ntsmc rms": f"{max(fdo['rms']):.2e}", "ntsmc rms": f"{max(plain['rms']):.2e}",
                          "observer helps": "yes" if max(fdo["rms"]) < max(plain["rms"]) else "NO"})
        results = run_battery(robot, "fdo-ntsmc", runner)
        ratios = [np.inf if r.max_abs_error_after_1s is None else r.max_abs_error_after_1s / r.tolerance
                  for r in results]
        closest = results[int(np.argmax(ratios))]
        battery.append({"robot": name, "dof": robot.dof, "passed": f"{sum(r.passed for r in results)}/{len(TASKS)}",
                        "closest task": closest.task, "its max|e| rad": f"{closest.max_abs_error_after_1s:.2e}",
                        "tolerance rad": f"{closest.tolerance:.1e}", "fraction of tolerance": f"{max(ratios):.2f}"})
    print_table(cells)
    held = sum(c["holds"] == "yes" for c in cells)
    helped = sum(c["observer helps"] == "yes" for c in cells)
    print(f"\n{held}/{len(cells)} cells hold max|e| after 1 s <= {GOAL_RAD:g} rad; "
          f"fdo-ntsmc's RMS is below ntsmc's on {helped}/{len(cells)}\n")
    print_table(battery)
    print(f"\nwall time {time.perf_counter() - started:.0f} s for {len(names)} robots")


if __name__ == "__main__":
    main(sys.argv[1:] or [name for name in CATALOG])
