"""The IMEX friction scheme against a fine-step explicit RK4 reference: how far each reported figure moves.

Run: ``python benchmarks/friction_accuracy.py``. For each case, the native plant runs the whole
scenario three times: ``explicit`` RK4 with friction in the right-hand side at its automatic
substeps (``|λ| h ≤ 0.25`` over the reference's configurations: the fine-step reference), the same
with twice those substeps (to show the reference has converged), and the default ``imex`` scheme
at its automatic substeps (``fdo_pin.sim.plant.imex_substeps``, more where a joint reverses:
``ReversalSubsteps``, whose mean per period is replayed from the recorded velocities). Printed: per
reported figure, the largest relative change over the joints, ``|imex − reference| / |reference|``.

z1 and xarm7 run ``ntsmc``: with the default FDO-NTSMC gains the closed loop is unstable on z1 (the
fine-step reference itself stops at t ≈ 0.71 s with a non-finite command, as the IMEX run does) and
chaotic on xarm7 (doubling the fine reference's substeps moves its figures by 43 %), so no
integrator can be held to 1 % there.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from common import print_table

from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.plant import prepare_run
from fdo_pin.sim.scenarios import make_scenario

FIGURES = ("rms", "max_abs_error_after_1s", "max_abs_error_steady", "torque_hf_rms", "torque_total_variation",
           "disturbance_estimation_rms", "saturated_fraction")
CASES = (("paper_3joint", "section7", "fdo-ntsmc"), ("ur5", "stress", "fdo-ntsmc"), ("panda", "stress", "fdo-ntsmc"), ("z1", "stress", "ntsmc"),
         ("xarm7", "stress", "ntsmc"))
LOCKS = {"paper_3joint": {"joint3": 0.0}}  # as `fdo-pin paper` runs Section 7 (dt = 3 ms)
TARGET = 0.01


def relative_changes(summary: dict, reference: dict) -> dict[str, float]:
    """Largest ``|x − x_ref| / |x_ref|`` over the joints of each figure (0 where both are 0)."""
    changes = {}
    for key in FIGURES:
        if reference[key] is None:
            continue
        x, y = np.atleast_1d(np.asarray(summary[key], float)), np.atleast_1d(np.asarray(reference[key], float))
        both_zero = (x == 0) & (y == 0)
        changes[key] = float(np.max(np.where(both_zero, 0.0, np.abs(x - y) / np.where(y == 0, 1.0, np.abs(y)))))
    return changes


def mean_substeps(robot, scenario, velocities: np.ndarray) -> float:
    """The IMEX run's substeps per period, from its recorded velocities (rigid joints: the friction's)."""
    rule = prepare_run(scenario.mismatch.apply(robot), scenario, "imex").reversal
    previous = np.vstack([velocities[:1], velocities[:-1]])
    return float(np.mean([rule.count(v, p) for v, p in zip(velocities, previous) if np.all(np.isfinite(v))]))


def main() -> None:
    rows = []
    for robot_name, scenario_name, controller in CASES:
        robot = load_robot(robot_name, lock=LOCKS.get(robot_name))
        scenario = make_scenario(robot, scenario_name)
        started = time.perf_counter()
        reference = run(robot, controller, scenario, plant="native", friction_scheme="explicit")
        substeps = reference.record.info.substeps
        reference_s = time.perf_counter() - started
        doubled = run(robot, controller, dataclasses.replace(scenario, substeps=2 * substeps), plant="native",
                      friction_scheme="explicit")
        imex = run(robot, controller, scenario, plant="native", friction_scheme="imex")
        change = relative_changes(imex.summary, reference.summary)
        convergence = relative_changes(doubled.summary, reference.summary)
        worst = max(change, key=change.get)
        rows.append({
            "robot": robot_name, "scenario": scenario_name, "controller": controller,
            "explicit substeps": substeps, "explicit s": f"{reference_s:.1f}",
            "imex substeps": imex.record.info.substeps,
            "imex mean substeps": f"{mean_substeps(robot, scenario, imex.record.signals['v']):.2f}",
            "imex s": f"{imex.wall_time_s:.2f}",
            **{key: f"{change[key]:.1e}" if key in change else "-" for key in FIGURES},
            "worst": f"{worst} {change[worst]:.1e}", "≤ 1 %": "yes" if change[worst] <= TARGET else "NO",
            "reference 2× substeps moves": f"{max(convergence.values()):.1e}",
        })
        print(rows[-1], flush=True)
    print("## Largest relative change of each reported figure, IMEX (automatic substeps) vs fine-step explicit RK4")
    print_table(rows)


if __name__ == "__main__":
    main()
