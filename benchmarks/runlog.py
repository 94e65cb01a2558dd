"""Run logging cost: the simulation's wall time without a log, with the MCAP record, with MCAP + rrd.

Run: ``python benchmarks/runlog.py [PLANT ...]`` (default: ``native pinocchio``). Controller
``fdo-ntsmc``; the paper arm on ``paper`` (10 s, 10,001 samples) and the Panda on ``stress`` (5 s,
5,001 samples). Times are the median over ``REPEATS`` runs of ``experiment.run``'s loop wall time
(sinks' writes and their final ``end`` included; opening the files, before the first sample, is not);
the files go to a temporary folder. Sizes are of the last run's files. Beside the wall times, the
process CPU time of the logged runs less the unlogged one's, ``log CPU s`` (the writers' work on
every thread, opening the files included, whatever the machine's load lets run in parallel).
"""

from __future__ import annotations

import itertools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from common import print_table

from fdo_pin.deploy.compile import compiled_controller
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.runlog import open_run_log
from fdo_pin.sim.scenarios import make_scenario

CASES = (("paper_2dof", "paper"), ("panda", "stress"))
CONTROLLER = "fdo-ntsmc"
REPEATS = 3
PLANTS = ("native", "pinocchio")  # `fdo-pin sim`'s default, and the Python reference with the compiled step
MIB = 2**20


def main() -> None:
    rows = []
    plants = sys.argv[1:] or PLANTS
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="fdo-pin-runlog-bench-") as folder:
        for (robot_name, scenario_name), plant in itertools.product(CASES, plants):
            robot = load_robot(robot_name)
            scenario = make_scenario(robot, scenario_name)
            step = compiled_controller(robot, CONTROLLER).step if plant == "pinocchio" else None
            options = {"plant": plant, "step_function": step}
            run(robot, CONTROLLER, scenario, **options)  # warm-up: controller build, caches
            times: dict[str, list[float]] = {"none": [], "mcap": [], "mcap+rrd": []}
            cpu: dict[str, list[float]] = {"none": [], "mcap": [], "mcap+rrd": []}
            for _ in range(REPEATS):
                started = time.process_time()
                times["none"].append(run(robot, CONTROLLER, scenario, **options).wall_time_s)
                cpu["none"].append(time.process_time() - started)
                for kind, rrd in (("mcap", False), ("mcap+rrd", True)):
                    with open_run_log(Path(folder), robot.name, CONTROLLER, rrd=rrd) as log:
                        started = time.process_time()
                        outcome = run(robot, CONTROLLER, scenario, sinks=log.sinks, **options)
                        cpu[kind].append(time.process_time() - started)
                        times[kind].append(outcome.wall_time_s)
            unlogged, mcap, both = (statistics.median(times[k]) for k in ("none", "mcap", "mcap+rrd"))
            log_cpu = statistics.median(cpu["mcap+rrd"]) - statistics.median(cpu["none"])
            rows.append({
                "robot": robot_name, "scenario": scenario_name, "plant": plant, "samples": scenario.steps + 1,
                "no log s": unlogged, "MCAP s": mcap, "MCAP+rrd s": both,
                "MCAP+rrd / no log": both / unlogged, "log CPU s": log_cpu,
                ".mcap MiB": log.mcap_path.stat().st_size / MIB, ".rrd MiB": log.rrd_path.stat().st_size / MIB,
            })
    print(f"controller {CONTROLLER}; median of {REPEATS} runs, wall time of the simulation loop; "
          f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after")
    print_table(rows, "{:.3f}")


if __name__ == "__main__":
    main()
