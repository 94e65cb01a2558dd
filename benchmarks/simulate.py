"""Closed-loop simulation speed per plant, and how closely the plants agree.

Run: ``python benchmarks/simulate.py [--no-commands]`` (``pip install -e '.[test]'`` brings MuJoCo). Two tables
(the second skipped with ``--no-commands``):

1. Per case, through ``fdo_pin.experiment.run`` with no log sink: wall time per simulated second
   (the simulator's loop, ``outcome.wall_time_s``; the library is built or loaded before timing)
   and × real time for each plant: ``native`` (median of 3), ``pinocchio`` (the Python reference,
   compiled controller step, 1 run) with the same integrator settings as native, and ``mujoco``
   (1 run; MuJoCo's RK4, so the fine-step ``explicit`` scheme). Agreement: the largest relative
   difference over every reported figure and joint, native vs pinocchio (same scheme and substeps)
   and native vs mujoco (native rerun with the explicit scheme). A plant that would take minutes
   runs a cut-down duration, stated in the table.
   Beside it, MuJoCo's bare engine: one open-loop ``mj_step`` of its ``implicitfast`` integrator
   with the step = the control period, on the same true model (:func:`fdo_pin.sim.mujoco_plant.mujoco_model`,
   no passive-force callback, no controller), timed interleaved with the native runs (median of 3
   batches of :data:`ENGINE_STEPS` steps, restarted from rest every second of simulated time so the
   falling arm stays finite), and the ratio native closed-loop period / engine step.
2. ``fdo-pin sim NAME --scenario stress --no-log`` for every robot of ``fdo-pin robots`` (and the
   Allegro hand, given as a path), wall time of the whole command: with the cache warm, and cold
   (an empty ``XDG_CACHE_HOME``, so the native library is generated and compiled).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import subprocess
import sys
import tempfile
import time

from common import print_table
from friction_accuracy import relative_changes

from fdo_pin.deploy.compile import compiled_controller
from fdo_pin.experiment import run
from fdo_pin.model.catalog import CATALOG, example_robot_data_dir
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.simulate import RunStopped

ALLEGRO = example_robot_data_dir() / "allegro_hand_description" / "urdf" / "allegro_right_hand.urdf"
# (label, target, scenario, controller, pinocchio duration, mujoco duration; None = the scenario's)
CASES = (
    ("paper_2dof", "paper_2dof", "paper", "fdo-ntsmc", None, None),
    ("ur5", "ur5", "stress", "fdo-ntsmc", None, None),
    ("panda", "panda", "stress", "fdo-ntsmc", None, None),
    ("z1", "z1", "stress", "ntsmc", None, 1.2),  # fdo-ntsmc's default loop is unstable on z1 (friction_accuracy.py)
    ("xarm7", "xarm7", "stress", "ntsmc", None, 1.2),  # fdo-ntsmc is chaotic there (friction_accuracy.py)
    ("allegro", str(ALLEGRO), "stress", "fdo-ntsmc", 1.2, 0.0),  # 0: not run (MuJoCo's RK4 would need 10⁶ substeps)
)
TARGETS = {"ur5": 300.0, "panda": 300.0, "paper_2dof": 1000.0}
ENGINE_STEPS = 5000  # mj_step calls per timed batch


def _engine_seconds(model, data, steps: int) -> float:
    """Wall time of one bare ``mj_step`` (s), over ``steps`` steps restarted from rest every simulated second."""
    import mujoco

    chunk = max(1, round(1.0 / model.opt.timestep))
    started, done = time.perf_counter(), 0
    while done < steps:
        mujoco.mj_resetData(model, data)
        count = min(chunk, steps - done)
        mujoco.mj_step(model, data, nstep=count)
        done += count
    return (time.perf_counter() - started) / steps


def _engine(robot, scenario):
    """MuJoCo's model of the scenario's true robot, ``implicitfast`` with the step = the control period."""
    import mujoco

    from fdo_pin.sim.mujoco_plant import mujoco_model

    model = mujoco_model(scenario.mismatch.apply(robot))
    model.opt.timestep = scenario.dt
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return model, mujoco.MjData(model)


def _timed(robot, controller, scenario, **options):
    outcome = run(robot, controller, scenario, **options)
    return outcome, outcome.wall_time_s / (scenario.steps * scenario.dt + scenario.dt)


def _worst(a: dict, b: dict) -> str:
    changes = relative_changes(a, b)
    return f"{max(changes.values()):.1e}" if changes else "-"


def plant_table() -> list[dict]:
    rows = []
    for label, target, scenario_name, controller, pinocchio_duration, mujoco_duration in CASES:
        robot = load_robot(target)
        scenario = make_scenario(robot, scenario_name)
        step = compiled_controller(robot, controller).step
        run(robot, controller, dataclasses.replace(scenario, duration=0.01), plant="native")  # build or load
        walls, engine_steps = [], []
        engine = _engine(robot, scenario) if mujoco_duration != 0.0 else None
        for _ in range(3):  # interleaved: a native run, then a batch of engine steps
            native, per_second = _timed(robot, controller, scenario, plant="native")
            walls.append(per_second)
            if engine is not None:
                engine_steps.append(_engine_seconds(*engine, ENGINE_STEPS))
        native_s = statistics.median(walls)
        period_us = native_s * scenario.dt * 1e6
        engine_us = statistics.median(engine_steps) * 1e6 if engine_steps else None
        info = native.record.info
        short = dataclasses.replace(scenario, duration=pinocchio_duration or scenario.duration)
        native_short = native if pinocchio_duration is None else run(robot, controller, short, plant="native")
        pinocchio, pinocchio_s = _timed(robot, controller, short, plant="pinocchio", step_function=step,
                                        backend="compiled")
        row = {
            "robot": label, "scenario": f"{scenario_name} {scenario.duration:g} s", "controller": controller,
            "scheme/substeps": f"{info.friction_scheme}/{info.substeps}",
            "native s/sim-s": f"{native_s:.2e}", "native ×RT": f"{1 / native_s:.0f}",
            "native µs/period": f"{period_us:.1f}",
            "mujoco implicitfast µs/step": "-" if engine_us is None else f"{engine_us:.1f}",
            "native / engine": "-" if engine_us is None else f"{period_us / engine_us:.1f}",
            "pinocchio s/sim-s": f"{pinocchio_s:.2e}" + ("" if pinocchio_duration is None else f" ({short.duration:g} s)"),
            "pinocchio ×RT": f"{1 / pinocchio_s:.1f}", "native / pinocchio speed": f"{pinocchio_s / native_s:.0f}",
            "max rel diff native-pinocchio": _worst(native_short.summary, pinocchio.summary),
        }
        if mujoco_duration == 0.0:
            row.update({"mujoco s/sim-s": "-", "mujoco ×RT": "-", "max rel diff native-mujoco": "-"})
        else:
            cut = dataclasses.replace(scenario, duration=mujoco_duration or scenario.duration)
            try:
                mujoco_run, mujoco_s = _timed(robot, controller, cut, plant="mujoco", step_function=step,
                                              backend="compiled")
                explicit = run(robot, controller, cut, plant="native", friction_scheme="explicit")
                row.update({"mujoco s/sim-s": f"{mujoco_s:.2e}" + ("" if mujoco_duration is None else f" ({cut.duration:g} s)"),
                            "mujoco ×RT": f"{1 / mujoco_s:.1f}",
                            "max rel diff native-mujoco": _worst(explicit.summary, mujoco_run.summary)
                            + f" (explicit/{mujoco_run.record.info.substeps})"})
            except RunStopped as stopped:
                row.update({"mujoco s/sim-s": f"stopped: {stopped}", "mujoco ×RT": "-", "max rel diff native-mujoco": "-"})
        rows.append(row)
        print(row, file=sys.stderr, flush=True)
    return rows


def _command_seconds(target: str, environment: dict) -> tuple[float, str]:
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "fdo_pin.cli", "sim", target, "--scenario", "stress", "--no-log"],
                            capture_output=True, text=True, env=environment, check=False)
    last = (result.stderr.strip().splitlines() or ["ok"])[-1] if result.returncode else "ok"
    return time.perf_counter() - started, last


def command_table() -> list[dict]:
    rows = []
    for name in [*CATALOG, str(ALLEGRO)]:
        cold_cache = tempfile.mkdtemp(prefix="fdo-pin-cold-")
        cold, _ = _command_seconds(name, {**os.environ, "XDG_CACHE_HOME": cold_cache})
        _command_seconds(name, dict(os.environ))  # fills the user's cache if this robot was never run
        warm, outcome = _command_seconds(name, dict(os.environ))
        rows.append({"robot": "allegro_right_hand" if name == str(ALLEGRO) else name,
                     "warm cache s": f"{warm:.1f}", "cold cache s": f"{cold:.1f}", "< 10 s warm": "yes" if warm < 10 else "NO",
                     "outcome": outcome.removeprefix("fdo-pin: ")})
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


SPEEDUP_TARGET = 50  # native / pinocchio: the speed-up the native plant is built for


def _verdict(value: float, target: float) -> str:
    return "met" if value >= target else "NOT met"


def main() -> None:
    commands = "--no-commands" not in sys.argv[1:]  # --no-commands: the plant table only
    started, load_before = time.perf_counter(), os.getloadavg()[0]
    rows = plant_table()
    print("## Wall time per simulated second and × real time per plant (native: median of 3 runs; "
          "max rel diff: over every reported figure and joint)")
    print_table(rows)
    for label, target in TARGETS.items():
        row = next(r for r in rows if r["robot"] == label)
        ratio, speedup = float(row["native ×RT"]), float(row["native / pinocchio speed"])
        print(f"- {label}: native {ratio:.0f}× real time (target ≥ {target:g}×: {_verdict(ratio, target)}); "
              f"{speedup:.0f}× the pinocchio plant (target ≥ {SPEEDUP_TARGET}×: {_verdict(speedup, SPEEDUP_TARGET)})")
    if commands:
        print()
        print("## `fdo-pin sim NAME --scenario stress --no-log`, wall time of the command (s)")
        print_table(command_table())
    print(f"load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after; "
          f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
