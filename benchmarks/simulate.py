"""Closed-loop simulation speed: wall time per simulated second, CasADi VM vs compiled C vs plain numpy.

Run: ``python benchmarks/simulate.py``. Every controller in ``fdo_pin.controllers.REGISTRY`` runs
through ``fdo_pin.experiment.run`` (no log sink) on the paper arm (``paper``, 10 s) and on UR5 and
Panda (``stress`` cut to ``SHORT_DURATION`` s), with the CasADi SX VM step and with the compiled
step (``compiled_controller(...).step``, a ctypes call into the cached shared library; the library is
built or loaded before timing). The wall time is the simulator's loop (``outcome.wall_time_s``):
controller, RK4 plant (Pinocchio ABA on the true model), the nominal ABA for T_d and the in-memory
record. Median over 5 runs (paper arm) or 3 (UR5, Panda).

Baseline, same process, same reference, plant, substeps and dt: a plain numpy loop of computed-torque
control, ``tau = pin.rnea(model, data, q, v, a_ref - kd ė - kp e)`` on the nominal model
(kp = 400 s⁻², kd = 40 s⁻¹, the computed-torque defaults; no saturation), then ``plant.advance``;
it records q only. ``× numpy`` = fdo-pin's wall time / the baseline's (> 1: slower than the baseline).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time

import numpy as np
import pinocchio as pin

from common import print_table
from fdo_pin.compile import compiled_controller
from fdo_pin.controllers import REGISTRY
from fdo_pin.experiment import run
from fdo_pin.plant import Plant, automatic_substeps
from fdo_pin.robot import load_robot
from fdo_pin.scenarios import make_scenario

SHORT_DURATION = 2.0  # s, UR5 and Panda
# (robot, scenario, duration or None for the scenario's own, runs per case: the median is reported)
CASES = (("paper_2dof", "paper", None, 5), ("ur5", "stress", SHORT_DURATION, 3), ("panda", "stress", SHORT_DURATION, 3))
KP, KD = 400.0, 40.0
TARGET_REAL_TIME = 20.0  # × real time, paper arm, Python-callable path


def numpy_computed_torque(robot, scenario) -> tuple[float, float]:
    """Wall time (s) of the plain numpy / Pinocchio loop, and its worst joint RMS error from rms_start (rad)."""
    true_robot = scenario.mismatch.apply(robot)
    substeps = scenario.substeps or automatic_substeps(true_robot, scenario.friction, scenario.q0, scenario.dt)
    plant = Plant(true_robot, scenario.friction, scenario.external, substeps)
    times = np.arange(scenario.steps + 1) * scenario.dt
    q_ref, v_ref, a_ref = scenario.trajectory.evaluate(times)
    model, data = robot.model, robot.model.createData()
    continuous = model.nq != model.nv
    dt = scenario.dt
    q, v = scenario.q0.astype(float).copy(), scenario.v0.astype(float).copy()
    record = np.empty((times.size, robot.dof))
    started = time.perf_counter()
    for k in range(times.size):
        record[k] = q
        q_pin = robot.pinocchio_q(q) if continuous else q
        tau = pin.rnea(model, data, q_pin, v, a_ref[k] - KD * (v - v_ref[k]) - KP * (q - q_ref[k])).copy()
        q, v, _ = plant.advance(q, v, tau, times[k], dt)
    wall = time.perf_counter() - started
    return wall, _worst_rms(times, record, q_ref, scenario.rms_start)


def _worst_rms(t: np.ndarray, q: np.ndarray, q_ref: np.ndarray, start: float) -> float:
    window = t >= start - 1e-12
    return float(np.sqrt(np.mean((q[window] - q_ref[window]) ** 2, axis=0)).max())


def main() -> None:
    script_started = time.perf_counter()
    load_before = os.getloadavg()[0]
    rows, checks, paper_compiled_rt, builds, casadi_rt = [], [], {}, [], []
    for robot_name, scenario_name, duration, repeats in CASES:
        robot = load_robot(robot_name)
        scenario = make_scenario(robot, scenario_name)
        if duration is not None:
            scenario = dataclasses.replace(scenario, duration=duration)
        simulated = scenario.steps * scenario.dt + scenario.dt  # samples 0..N, each holds for dt
        label = f"{scenario_name} {scenario.duration:g} s"
        baseline_walls, baseline_rms = [], 0.0
        for _ in range(repeats):
            wall, baseline_rms = numpy_computed_torque(robot, scenario)
            baseline_walls.append(wall)
        baseline = statistics.median(baseline_walls) / simulated
        rows.append({
            "robot": robot_name, "scenario": label, "controller": "numpy CTC baseline",
            "casadi s/sim-s": "-", "casadi ×RT": "-", "casadi × numpy": "-",
            "compiled s/sim-s": f"{baseline:.3f}", "compiled ×RT": f"{1 / baseline:.1f}", "compiled × numpy": "1.00",
        })
        for name in REGISTRY:
            started = time.perf_counter()
            compiled = compiled_controller(robot, name)
            builds.append((f"{robot_name}/{name}", time.perf_counter() - started, compiled.from_cache))
            per_second, all_walls = {}, {}
            for backend in ("casadi", "compiled"):
                step = compiled.step if backend == "compiled" else None
                walls = []
                for _ in range(repeats):
                    outcome = run(robot, name, scenario, step_function=step, backend=backend)
                    walls.append(outcome.wall_time_s)
                per_second[backend] = statistics.median(walls) / simulated
                all_walls[backend] = walls
                if name == "computed-torque" and backend == "compiled":
                    record = outcome.record
                    fdo_rms = _worst_rms(record.t, record.signals["q"], record.signals["q_ref"], scenario.rms_start)
                    checks.append(f"{robot_name}: worst joint RMS error from t = {scenario.rms_start:g} s, numpy "
                                  f"baseline {baseline_rms:.3e} rad, fdo-pin computed-torque {fdo_rms:.3e} rad")
            if robot_name == "paper_2dof":
                casadi_rt.append(1 / per_second["casadi"])
                paper_compiled_rt[name] = (1 / per_second["compiled"], simulated / min(all_walls["compiled"]))
            rows.append({
                "robot": robot_name, "scenario": label, "controller": name,
                "casadi s/sim-s": f"{per_second['casadi']:.3f}", "casadi ×RT": f"{1 / per_second['casadi']:.1f}",
                "casadi × numpy": f"{per_second['casadi'] / baseline:.2f}",
                "compiled s/sim-s": f"{per_second['compiled']:.3f}", "compiled ×RT": f"{1 / per_second['compiled']:.1f}",
                "compiled × numpy": f"{per_second['compiled'] / baseline:.2f}",
            })

    print(f"## Wall time per simulated second (median of 5 runs on the paper arm, `paper` 10 s; of 3 on UR5 and Panda, "
          f"`stress` cut to {SHORT_DURATION:g} s; ×RT = simulated s / wall s; × numpy = wall / numpy baseline wall)")
    print_table(rows)
    print()
    worst = min(paper_compiled_rt, key=lambda name: paper_compiled_rt[name][0])
    met = all(median >= TARGET_REAL_TIME for median, _ in paper_compiled_rt.values())
    print(f"target ≥ {TARGET_REAL_TIME:g}× real time on the paper arm, compiled step called from Python: "
          f"{'met' if met else 'NOT met'} for the median of every controller (slowest: {worst} at "
          f"{paper_compiled_rt[worst][0]:.1f}× median, {paper_compiled_rt[worst][1]:.1f}× best run); the CasADi VM "
          f"step reaches {min(casadi_rt):.1f}–{max(casadi_rt):.1f}×")
    for line in checks:
        print(line)
    cached = sum(1 for _, _, from_cache in builds if from_cache)
    build_s = sum(seconds for _, seconds, _ in builds)
    print(f"compiled libraries: {cached}/{len(builds)} loaded from cache, {build_s:.1f} s to build or load (untimed)")
    print(f"load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after; "
          f"total run time {time.perf_counter() - script_started:.0f} s")


if __name__ == "__main__":
    main()
