"""The ``fdo-pin`` command line: each subcommand validates its input here, at the edge.

Bad input prints one line ``fdo-pin: <input>: <problem>`` to stderr and exits with status 2; a run
that stops, or whose error diverges (:func:`fdo_pin.sim.metrics.run_verdict`), exits with 1; ``--json`` prints one strict JSON document (:mod:`fdo_pin.output`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING


def _interrupted_while_loading(signum, frame) -> None:
    """Ctrl-C while fdo-pin's modules load (a second or two: Pinocchio, CasADi, rerun): nothing has
    run or been written yet, so the command ends there, as an interrupted one, without a traceback."""
    os.write(2, b"fdo-pin: interrupted\n")
    os._exit(130)


try:  # only the main thread may set it; elsewhere Python's own handling stays
    _SIGINT_BEFORE_LOADING = signal.signal(signal.SIGINT, _interrupted_while_loading)
except ValueError:
    _SIGINT_BEFORE_LOADING = None

# rerun's Rust side logs its own errors (a full disk) to stderr; fdo-pin reports them in its one line.
# Read when rerun is imported (by the commands that log); RUST_LOG set by the user wins.
os.environ.setdefault("RUST_LOG", "off")

# Only what every command needs is imported here: the heavy libraries (CasADi, Pinocchio, rerun, Dask)
# are imported by the commands that use them, so `--version`, `--help` and `robots` start at once.
from . import __version__  # noqa: E402
from .errors import FdoPinError, OutputError, RunStopped  # noqa: E402
from .model.catalog import CATALOG, DEFAULT_TARGET  # noqa: E402
from .output import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, add_json_argument, emit  # noqa: E402
from .runlog.commands import (  # noqa: E402
    DEFAULT_LOG_DIR,
    add_commands,
    add_log_arguments,
    run_log_for,
)

if TYPE_CHECKING:
    from .model.robot import Robot

if _SIGINT_BEFORE_LOADING is not None and signal.getsignal(signal.SIGINT) is _interrupted_while_loading:
    signal.signal(signal.SIGINT, _SIGINT_BEFORE_LOADING)

EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE  # what a shell reports for a CLI that `head` stopped reading


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit status 2), not usage + error."""

    def error(self, message: str):
        self.exit(2, f"fdo-pin: {message} (see `{self.prog} --help`)\n")


def _parse_lock(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value) if sep else 0.0
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME or NAME=VALUE") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{text!r}: value must be finite")
    return name, number


def _parse_chain(text: str) -> tuple[str, str]:
    base, sep, tip = text.partition(":")
    if not (sep and base and tip):
        raise argparse.ArgumentTypeError(f"{text!r}: expected BASE_LINK:TIP_LINK")
    return base, tip


def _add_target(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument(
        "target",
        nargs=None if required else "?",
        help="URDF path or robot name (see `fdo-pin robots`)",
    )
    parser.add_argument(
        "--lock",
        action="append",
        type=_parse_lock,
        default=[],
        metavar="NAME[=VALUE]",
        help="lock a joint at VALUE (rad or m, default 0); repeatable",
    )
    parser.add_argument(
        "--chain",
        type=_parse_chain,
        default=None,
        metavar="BASE_LINK:TIP_LINK",
        help="keep the joints from BASE_LINK down to TIP_LINK, lock all others (at 0 clipped into "
             "their limits; --lock sets another value)",
    )


def _load(args: argparse.Namespace, target: str) -> Robot:
    from .model.robot import load_robot

    return load_robot(target, lock=dict(args.lock), chain=args.chain)


def _format_limit(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:g}"


def command_robots(args: argparse.Namespace) -> int:
    """List the robots known by name with their DOF (or why one is unavailable), without loading them."""
    rows = []
    for name, entry in CATALOG.items():
        path = entry.urdf_path
        problem = None if path.is_file() else f"no URDF at {path}"
        rows.append({"name": name, "dof": entry.dof if problem is None else None, "urdf": str(path),
                     "chain": None if entry.chain is None else ":".join(entry.chain), "problem": problem})
    lines = [f"{'name':<28} {'dof':>3}  urdf"]
    for row in rows:
        dof = row["dof"] if row["problem"] is None else f"unavailable ({row['problem']})"
        chain = f"  --chain {row['chain']}" if row["chain"] else ""
        lines.append(f"{row['name']:<28} {dof:>3}  {row['urdf']}{chain}")
    emit(args.json, rows, "\n".join(lines))
    return EXIT_OK


def describe_robot(robot: Robot) -> dict:
    """The ``info --json`` document: the model, each joint's limits and constants (SI units; an
    unbounded limit is ``null``), and the sizes of its CasADi functions."""
    from .deploy.codegen import c_identifier
    from .model.dynamics import dynamics_functions

    dynamics = dynamics_functions(robot)
    masses = robot.link_masses
    joints = [{
        "name": name, "type": robot.joint_kinds[i], "lower": robot.position_lower[i],
        "upper": robot.position_upper[i], "velocity_limit": robot.velocity_limit[i],
        "effort_limit": robot.effort_limit[i], "armature": robot.armature[i],
        "viscous_friction": robot.viscous_friction[i], "coulomb_friction": robot.coulomb_friction[i],
        "mass_kg": masses[name],
    } for i, name in enumerate(robot.joint_names)]
    return {
        "robot": robot.name, "c_identifier": c_identifier(robot.name), "urdf": str(robot.urdf_path),
        "sidecar": None if robot.sidecar_path is None else str(robot.sidecar_path),
        "chain": None if robot.chain is None else ":".join(robot.chain),
        "nq": robot.model.nq, "nv": robot.model.nv, "dof": robot.dof, "locked": dict(robot.locked),
        "joints": joints, "total_moving_mass_kg": sum(masses.values()),
        "instructions": dynamics.instruction_counts(), "forward_dynamics": dynamics.forward_dynamics_method,
    }


def _format_info(info: dict) -> str:
    lines = [f"robot {info['robot']}: {info['urdf']}", f"C identifier (codegen, compiled steps): {info['c_identifier']}",
             f"sidecar: {info['sidecar'] or 'none'}"]
    if info["chain"]:
        lines.append(f"chain: {info['chain']}")
    lines.append(f"nq = {info['nq']} (Pinocchio), nv = {info['nv']}, fdo-pin coordinates n = {info['dof']}")
    if info["locked"]:
        lines.append("locked: " + ", ".join(f"{k} = {v:g}" for k, v in info["locked"].items()))
    lines.append(
        f"{'joint':<28} {'type':<10} {'lower':>9} {'upper':>9} {'vel lim':>8} {'effort':>8} "
        f"{'armature':>9} {'viscous':>8} {'coulomb':>8} {'mass kg':>8}"
    )
    for joint in info["joints"]:
        lines.append(
            f"{joint['name']:<28} {joint['type']:<10} {_format_limit(joint['lower']):>9} "
            f"{_format_limit(joint['upper']):>9} {_format_limit(joint['velocity_limit']):>8} "
            f"{_format_limit(joint['effort_limit']):>8} {joint['armature']:>9g} {joint['viscous_friction']:>8g} "
            f"{joint['coulomb_friction']:>8g} {joint['mass_kg']:>8.4g}"
        )
    lines.append(f"total moving mass: {info['total_moving_mass_kg']:.4g} kg")
    lines.append("CasADi SX instructions: " + ", ".join(f"{k} {v}" for k, v in info["instructions"].items()))
    lines.append(f"forward dynamics (ddq) by: {info['forward_dynamics']}")
    return "\n".join(lines)


def command_info(args: argparse.Namespace) -> int:
    """Describe a robot: joints, limits, masses, armature and symbolic function sizes."""
    info = describe_robot(_load(args, args.target))
    emit(args.json, info, lambda: _format_info(info))
    return EXIT_OK


def _positive_seconds(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise FdoPinError(name, f"must be a positive number of seconds, got {value!r}")


class _Runner:
    """Runs (robot, controller, scenario) -> RunOutcome, logging each as the options ask.

    The backend and plant are checked once, at construction; a fallback note is said once, after a
    run (so that a refusal stays one line). A log cut short by a full disk is said in one line (its
    run's summary is still returned), makes :attr:`failed` true (the command exits 1), and the later
    runs of the command are not logged.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        from .deploy.compile import check_backend
        from .sim.simulate import choose_plant

        check_backend(args.backend)
        self.plant, plant_note = choose_plant(args.plant)
        self._notes = [plant_note] if plant_note else []
        self._said: set[str] = set()
        self.args = args
        self.failed = False

    def __call__(self, robot: Robot, controller_name: str, scenario, overrides=None, source="config", where=None):
        """Simulate one run and return its outcome, with ``log``, ``backend`` and ``plant`` in its summary."""
        from .experiment import run_resolved
        from .sim.runspec import RunSpec, resolve_run

        args, plant = self.args, self.plant
        spec = RunSpec(robot, controller_name, {} if overrides is None else overrides, source, where,
                       scenario.hardware, plant, args.backend, args.rule_base)
        resolved = resolve_run(spec, scenario.dt)  # the gains refused before any file
        _, backend, note = resolved.step
        if note and note not in self._said:
            self._notes.append(note)
        if self.failed and not args.no_log:
            self._notes.append(f"{args.log_dir}: {controller_name} on {robot.name} is not logged (a log before it "
                               "filled the disk)")
        from .runlog.log_files import no_run_log

        log = no_run_log() if self.failed else run_log_for(args, robot.name, controller_name)
        try:
            with log, _progress(f"{robot.name} {controller_name}") as progress:
                outcome = run_resolved(resolved, scenario, log.sinks, progress=progress)
        except RunStopped as stopped:  # what `--json` prints then: which run, why, and its log
            stopped.document = {"robot": robot.name, "controller": controller_name, "scenario": scenario.name,
                                "verdict": "stopped", "stopped": str(stopped), "log": log.paths(), "plant": plant, "backend": backend}
            raise
        if log.problem:
            self.failed = True
            self._notes.append(f"{log.mcap_path}: {log.problem}")
        while self._notes:
            self._said.add(self._notes[0])
            print(f"fdo-pin: {self._notes.pop(0)}", file=sys.stderr)
        outcome.summary["log"] = log.paths()
        outcome.summary["backend"] = backend
        outcome.summary["plant"] = plant
        return outcome

    def exit_status(self, ok: bool = True) -> int:
        """:data:`EXIT_OK` if ``ok`` and every log was written whole, else :data:`EXIT_FAILED`."""
        return EXIT_OK if ok and not self.failed else EXIT_FAILED


PROGRESS_DELAY_S = 2.0  # a run shorter than this shows no progress bar


@contextlib.contextmanager
def _progress(label: str):
    """A progress callback for :func:`fdo_pin.sim.simulate.simulate`: a bar on stderr (tqdm) that appears
    after :data:`PROGRESS_DELAY_S` of wall time, only when stderr is a terminal; else ``None``."""
    if not sys.stderr.isatty():
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=1, desc=label, unit="sample", delay=PROGRESS_DELAY_S, file=sys.stderr, leave=False) as bar:
        def update(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        yield update


def _format_summary(summary: dict) -> str:
    """The readable form of one run's summary: a per-joint table."""
    lines = [
        f"robot {summary['robot']}, controller {summary['controller']}, scenario {summary['scenario']}, "
        f"dt = {summary['dt'] * 1e3:g} ms, duration = {summary['duration']:g} s, plant {summary.get('plant')}, "
        f"backend {summary.get('backend')}",
        f"{'joint':<24}{'rms rad':>12}{'max|e| >1s':>12}{'max|e| steady':>14}{'torque HF':>11}{'torque TV':>11}"
        f"{'T_d - Ω rms':>13}",
    ]
    estimation = summary["disturbance_estimation_rms"] or [None] * len(summary["joints"])
    columns = (("rms", ".3e", 12), ("max_abs_error_after_1s", ".3e", 12), ("max_abs_error_steady", ".3e", 14),
               ("torque_hf_rms", ".3g", 11), ("torque_total_variation", ".4g", 11))
    for i, joint in enumerate(summary["joints"]):
        cells = [(summary[key][i], spec, width) for key, spec, width in columns] + [(estimation[i], ".3g", 13)]
        lines.append(f"{joint:<24}" + "".join(
            f"{'-' if value is None else format(value, spec):>{width}}" for value, spec, width in cells))
    from .sim.metrics import DIVERGED_ERROR_RAD

    lines.append(f"saturated fraction: {summary['saturated_fraction']:.4f}")
    lines.append(f"verdict: {summary['verdict']} (tolerance {summary['tolerance']:.3g} rad, diverged beyond "
                 f"{DIVERGED_ERROR_RAD:g} rad)")
    log = summary.get("log")
    lines.append(f"log: {log['mcap']} (record), {log['rrd']} (view)" if log else "log: none (--no-log)")
    return "\n".join(lines)


def command_sim(args: argparse.Namespace) -> int:
    """Simulate one controller on one scenario and print its summary."""
    from .config import check_run_size, load_config, override_scenario
    from .control.controllers import controller_spec
    from .sim.metrics import DIVERGED_ERROR_RAD
    from .sim.scenarios import make_scenario, require_scenario
    from .sim.simulate import plant_friction_scheme

    controller_spec(args.controller)  # refuse unknown names before loading anything
    require_scenario(args.scenario)
    _positive_seconds("--duration", args.duration)
    config = load_config(args.config)
    if args.seed is not None and args.scenario != "random":
        raise FdoPinError("--seed", f"draws the random scenario; {args.scenario!r} is fixed")
    robot = _load(args, args.target or str(DEFAULT_TARGET))
    scenario = make_scenario(robot, args.scenario, seed=0 if args.seed is None else args.seed)
    scenario = override_scenario(scenario, config.scenario, config.path)  # checked even where --duration wins
    scenario = dataclasses.replace(scenario, hardware=config.hardware_for(robot))
    if args.duration is not None:
        scenario = override_scenario(scenario, {"duration": args.duration}, "--duration")
    runner = _Runner(args)
    size_source = "--duration" if args.duration is not None or config.path is None else config.path
    check_run_size(robot, scenario, size_source, plant_friction_scheme(runner.plant))
    outcome = runner(robot, args.controller, scenario, config.controller, config.path or "config",
                     config.range_for(robot))
    emit(args.json, outcome.summary, lambda: _format_summary(outcome.summary))
    diverged = outcome.summary["diverged"]
    if diverged is not None:  # after the summary, so that stdout is whole
        print(f"fdo-pin: run diverged: joint {diverged['joint']}'s error left ±{DIVERGED_ERROR_RAD:g} rad at "
              f"t = {diverged['t']:.4f} s", file=sys.stderr)
    return runner.exit_status(diverged is None)


def command_paper(args: argparse.Namespace) -> int:
    """Reproduce Sections 6 and 7 and print them beside the paper's numbers."""
    from .campaigns.paper import PAPER_PLATFORM, format_report, section6, section7

    run_one = _Runner(args)
    result = {"section6": section6(run_one), "section7": section7(run_one),
              "section7_platform": section7(run_one, PAPER_PLATFORM)}
    runs = [row for section in result.values() for row in section["rows"]]
    result["logs"] = [row["log"] for row in runs if row["log"]]
    files = sum(1 for log in result["logs"] for path in log.values() if path)
    where = (f"logs: {len(result['logs'])} runs, {files} files (.mcap record, .rrd view) in {args.log_dir}/"
             if result["logs"] else "logs: none (--no-log)")
    emit(args.json, result, lambda: f"{format_report(result)}\n{where}")
    return run_one.exit_status()


def _joint_report(spec, hardware) -> list[dict]:
    """:func:`fdo_pin.campaigns.check.joint_report` for ``spec`` (:class:`fdo_pin.sim.runspec.RunSpec`)
    at the 1 ms period."""
    from .campaigns.check import joint_report
    from .sim.metrics import REFERENCE_PERIOD_S
    from .sim.runspec import resolve_run

    resolved = resolve_run(spec, REFERENCE_PERIOD_S)
    return joint_report(resolved.robot, resolved.controller, resolved.values, hardware, REFERENCE_PERIOD_S)


def _format_check(robot: str, controller: str, results, joints: list[dict], hardware) -> str:
    applicable = [result for result in results if result.applies]
    passed = sum(result.passed for result in applicable)
    drive = ", ".join(f"{key} = {value}" for key, value in hardware.table().items()) or "ideal"
    lines = [f"check {robot}, controller {controller}: {passed}/{len(applicable)} tasks passed",
             f"drive: {drive}",
             f"{'joint':<24}{'N·m/mrad':>10}{'saturates at':>14}{'delay margin':>14}   (at rest, 1 ms period)"]
    for row in joints:
        saturation = "-" if row["saturation_error_rad"] is None else f"{row['saturation_error_rad'] * 1e3:.3g} mrad"
        lines.append(f"{row['joint']:<24}{row['torque_per_mrad']:>10.3g}{saturation:>14}"
                     f"{row['delay_margin_s'] * 1e3:>11.3g} ms")
    lines.append(f"{'task':<18}{'max|e| >1s':>12}{'tolerance':>11}  {'worst joint':<22}{'rms worst':>11}"
                 f"{'saturated':>11}{'HF/limit':>10}  verdict")
    for result in results:
        if not result.applies:
            lines.append(f"{result.task:<18}{'-':>12}{result.tolerance:>11.2e}  {'-':<22}{'-':>11}{'-':>11}{'-':>10}  "
                         f"{result.stopped}")
            continue
        if result.stopped is not None:
            lines.append(f"{result.task:<18}{'-':>12}{result.tolerance:>11.2e}  {'-':<22}{'-':>11}{'-':>11}  "
                         f"FAIL: {result.stopped}")
            continue
        lines.append(f"{result.task:<18}{result.max_abs_error_after_1s:>12.2e}{result.tolerance:>11.2e}  "
                     f"{result.worst_joint:<22}{result.rms_worst:>11.2e}{result.saturated_fraction:>11.3f}"
                     f"{result.torque_hf_fraction * 100:>9.2f}%  {'pass' if result.passed else 'FAIL'}")
    return "\n".join(lines)


def _refuse_bad_battery_input(args, robot: Robot, specs, tasks) -> None:
    """What is wrong for every task is bad input (exit 2), not 13 failed tasks: an unknown rule
    base, a config's gains refused at the battery's shortest control period (a gain refused there,
    say a non-finite one or an FDO with h·σ ≥ 2, is refused at every longer one), an unusable
    ``--log-dir``. Gains refused only at a task's longer period fail that task."""
    from .runlog.commands import require_log_folder
    from .sim.runspec import resolve_run

    shortest = min(task.scenario(robot).dt for task in tasks)
    for spec in specs:
        resolve_run(spec, shortest)
    require_log_folder(args)


def command_check(args: argparse.Namespace) -> int:
    """Run the robustness battery (fdo_pin.campaigns.check) on an arm; exit 1 when any task fails."""
    from dataclasses import asdict

    from .campaigns.check import TASK_NAMES, TASKS, run_battery
    from .config import load_config
    from .control.controllers import controller_spec
    from .sim.runspec import RunSpec

    controllers = args.controller or ["fdo-ntsmc"]
    for name in controllers:
        controller_spec(name)
    unknown = [name for name in args.task if name not in TASK_NAMES]
    if unknown:
        raise FdoPinError(unknown[0], f"unknown task; choose from {', '.join(TASK_NAMES)}")
    tasks = tuple(task for task in TASKS if not args.task or task.name in args.task)
    config = load_config(args.config)
    if config.scenario:
        raise FdoPinError(config.path, "[scenario] settings do not apply to check: each task sets its own")
    robot = _load(args, args.target)
    where = config.range_for(robot)
    args.no_log = args.log_dir is None
    run_one = _Runner(args)
    hardware = config.hardware_for(robot)
    specs = [RunSpec(robot, name, config.controller, config.path or "config", where, hardware, run_one.plant,
                     args.backend, args.rule_base) for name in controllers]
    _refuse_bad_battery_input(args, robot, specs, tasks)

    def run(robot, controller_name, scenario):
        return run_one(robot, controller_name, scenario, config.controller, config.path or "config", where)

    report = [{"controller": spec.controller, "results": run_battery(robot, spec.controller, run, tasks, hardware),
               "joints": _joint_report(spec, hardware)} for spec in specs]
    failed = any(not result.passed for entry in report for result in entry["results"])
    document = {"robot": robot.name, "passed": not failed, "hardware": hardware.table(), "controllers": [
        {"controller": entry["controller"], "passed": all(r.passed for r in entry["results"]),
         "joints": entry["joints"], "tasks": [asdict(r) for r in entry["results"]]} for entry in report]}
    emit(args.json, document, lambda: "\n\n".join(
        _format_check(robot.name, entry["controller"], entry["results"], entry["joints"], hardware)
        for entry in report))
    return run_one.exit_status(not failed)


def command_codegen(args: argparse.Namespace) -> int:
    """Write self-contained C99 for a robot's dynamics and controllers, with build files."""
    from .config import load_config
    from .deploy.bundle import write_deployment

    config = load_config(args.config)
    if config.scenario:
        raise FdoPinError(config.path, "[scenario] settings do not apply to codegen")
    robot = _load(args, args.target)
    controllers = args.controller or ["fdo-ntsmc"]
    hardware = config.hardware_for(robot)
    written = write_deployment(robot, controllers, args.output, force=args.force, rule_base=args.rule_base,
                               overrides=config.controller, source=config.path or "config",
                               where=config.range_for(robot), hardware=hardware)
    document = {"robot": robot.name, "controllers": list(dict.fromkeys(controllers)), "output": str(args.output),
                "hardware": hardware.table(), "files": [str(path) for path in written]}
    overridden = [origin for table, origin in ((robot.controller_defaults, robot.sidecar_path),
                                               (config.controller, config.path)) if table]
    if overridden and not hardware.ideal:  # gains given by hand were not designed for this drive
        print(f"fdo-pin: {overridden[-1]}: its [controller] gains replace those designed for the drive "
              f"({hardware.describe()}); the header says so", file=sys.stderr)
    emit(args.json, document, "\n".join(document["files"]))
    return EXIT_OK


def _format_open_loop(document: dict) -> str:
    """The readable form of an open-loop replay: a per-joint table."""
    lines = [f"open loop: {document['controller']} on {document['robot']}, {document['bag']} {document['topic']}: "
             f"{document['samples']} samples, dt = {document['dt'] * 1e3:g} ms (the stamps' mean spacing), reference "
             f"{document['reference']}",
             f"{'joint':<24}{'effort rms':>12}{'τ_ctrl − τ rms':>16}{'T_d rms':>11}{'T_d − Ω rms':>13}"]
    estimation = document["disturbance_estimation_rms"] or [None] * len(document["joints"])
    for i, joint in enumerate(document["joints"]):
        cells = [(document["effort_rms"][i], 12), (document["controller_minus_effort_rms"][i], 16),
                 (document["disturbance_rms"][i], 11), (estimation[i], 13)]
        lines.append(f"{joint:<24}" + "".join(f"{'-' if value is None else format(value, '.4g'):>{width}}"
                                               for value, width in cells))
    lines.append("units: N·m (torques), rad/s² (T_d, Ω)")
    log = document["log"]
    lines.append(f"log: {log['mcap']} (record), {log['rrd']} (view)")
    return "\n".join(lines)


def command_openloop(args: argparse.Namespace) -> int:
    """Run a controller open loop over a recorded bag (:mod:`fdo_pin.runlog.openloop`) and log it."""
    from .config import load_config
    from .control.controllers import build_controller, controller_spec
    from .control.gains import controller_values
    from .runlog.bag import read_joint_states
    from .runlog.log_files import open_run_log
    from .runlog.openloop import (
        RECORDED,
        control_period,
        open_loop_scenario,
        open_loop_summary,
        reference_trajectory,
        run_open_loop,
    )

    controller_spec(args.controller)  # refuse unknown names before loading anything
    config = load_config(args.config)
    if config.scenario or config.hardware:
        raise FdoPinError(config.path, "[scenario] and [hardware] settings do not apply to openloop: the bag is the run")
    robot = _load(args, args.target)
    states = read_joint_states(args.bag, robot.joint_names, args.topic, robot.locked)
    reference = None if args.reference == RECORDED else read_joint_states(
        args.bag, robot.joint_names, args.reference, robot.locked, effort=False)
    dt = control_period(states)
    scenario = open_loop_scenario(states, reference_trajectory(states, reference), args.reference, dt)
    controller = build_controller(robot, args.controller, args.rule_base)
    values = controller_values(robot, controller, dt, config.controller, config.path or "config",
                               config.range_for(robot))
    with open_run_log(args.log_dir, robot.name, f"{args.controller}-openloop") as log, \
            _progress(f"{robot.name} {args.controller} open loop") as progress:
        memory = run_open_loop(robot, controller, values, states, scenario, log.sinks, progress)
    document = {"robot": robot.name, "controller": args.controller, "bag": str(states.path), "topic": states.topic,
                "reference": args.reference, "samples": int(states.stamps_ns.size), "dt": dt,
                "joints": list(robot.joint_names), **open_loop_summary(memory), "log": log.paths()}
    if log.problem:
        print(f"fdo-pin: {log.mcap_path}: {log.problem}", file=sys.stderr)
    emit(args.json, document, lambda: _format_open_loop(document))
    return EXIT_FAILED if log.problem else EXIT_OK


def _add_plant_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", default="native", help="native (the whole loop compiled; the default where a C "
                        "compiler is found, else pinocchio), pinocchio (the Python reference), mujoco (needs the "
                        "[mujoco] extra)")
    parser.add_argument("--backend", default="auto", help="controller step of the pinocchio and mujoco plants: auto "
                        "(compiled if a C compiler is found), compiled, casadi")
    parser.add_argument("--rule-base", default=None, help="FDO rule base: full-state or per-joint "
                        "(default: full-state up to 2 joints)")
    add_json_argument(parser)


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    _add_plant_options(parser)
    add_log_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog="fdo-pin", description="Point fdo-pin at the URDF of an arm: a robust "
                                   "trajectory-tracking controller (FDO-NTSMC), its simulation, a log of every run "
                                   "and its C code.")
    parser.add_argument("--version", action="version", version=f"fdo-pin {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineArgumentParser)

    robots = commands.add_parser("robots", help="list robots known by name")
    add_json_argument(robots)
    robots.set_defaults(run=command_robots)

    info = commands.add_parser("info", help="describe a robot and its symbolic dynamics")
    _add_target(info)
    add_json_argument(info)
    info.set_defaults(run=command_info)

    sim = commands.add_parser("sim", help="simulate a controller in closed loop (default: the paper's arm)")
    _add_target(sim, required=False)
    sim.add_argument("--controller", default="fdo-ntsmc", help="controller name (default fdo-ntsmc)")
    sim.add_argument("--scenario", default="paper", help="paper, paper-mismatch, stress, hold, section7, random")
    sim.add_argument("--seed", type=int, default=None, metavar="N",
                     help="the random scenario's seed (default 0): reproduces run N of a sweep")
    sim.add_argument("--duration", type=float, default=None, metavar="S", help="simulated seconds")
    sim.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                     help="[controller] gain overrides and [scenario] settings")
    _add_run_options(sim)
    sim.set_defaults(run=command_sim)

    paper = commands.add_parser("paper", help="reproduce the paper's Section 6 table and Section 7 experiment")
    _add_run_options(paper)
    paper.set_defaults(run=command_paper)

    check = commands.add_parser("check", help="run the robustness battery on an arm (exit 1 if a task fails)")
    _add_target(check)
    check.add_argument("--controller", action="append", default=None, metavar="NAME",
                       help="controller to check (repeatable; default fdo-ntsmc)")
    check.add_argument("--task", action="append", default=[], metavar="NAME", help="run only these tasks (repeatable)")
    check.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                       help="[controller] gains and [operating_range] (the same file sim and codegen take)")
    _add_plant_options(check)
    check.add_argument("--log-dir", type=Path, default=None, metavar="DIR",
                       help="keep each task's .mcap/.rrd log here (default: no logs)")
    check.set_defaults(run=command_check)

    codegen = commands.add_parser("codegen", help="generate C99 for deployment")
    _add_target(codegen)
    codegen.add_argument("-o", "--output", type=Path, required=True, metavar="DIR", help="output folder")
    codegen.add_argument("--controller", action="append", default=None, metavar="NAME",
                         help="controller to generate (repeatable; default fdo-ntsmc)")
    codegen.add_argument("--rule-base", default=None, help="FDO rule base: full-state or per-joint")
    codegen.add_argument("--force", action="store_true", help="write into a non-empty output folder")
    codegen.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                         help="[controller] gains (e.g. from `fdo-pin tune`) and [operating_range] for the defaults, "
                         "[hardware]: the drive the headers name")
    add_json_argument(codegen)
    codegen.set_defaults(run=command_codegen)

    openloop = commands.add_parser(
        "openloop", help="run a controller open loop over a recorded ROS 2 bag (what it would have commanded)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run the controller and its observer over the sensor_msgs/JointState samples of a ROS 2 MCAP bag "
                    "(recorded on the arm or by another simulator), before the arm moves under it. Nothing is sent "
                    "anywhere: the run log (.mcap + .rrd, read by `report` and `replay`) holds, beside the recorded "
                    "effort, the torque the controller would have commanded and the observer's disturbance estimate.",
        epilog="""\
At each recorded sample (joints mapped by name to the URDF's order, whatever the bag's):
  * the controller step gets the recorded q, q̇ and the reference. --reference recorded (the
    default) is the recording itself, q_ref = q, q̇_ref = q̇, q̈_ref = the recorded q̇ differenced
    (central differences): the feedback is zero and what you see is the model + observer.
    --reference TOPIC takes q_ref, q̇_ref from another JointState topic of the bag (interpolated at
    the samples' times; it must span them) and the feedback acts on the arm's tracking error;
  * the observer advances with the recorded effort, the torque the arm was actually given;
  * logged: q, q̇, the reference, the recorded effort (/joint_states effort),
    under /fdo_pin/<controller>/ (Float64MultiArray): controller_torque (τ_ctrl, the step's
    saturated torque), torque_command (τ_cmd, before saturation), disturbance_estimate (Ω,
    rad/s²), true_disturbance (T_d = q̈ − f0 − b0 τ from the recording, rad/s²) and the
    controller's other diagnostics.
With the nominal model the arm's, Ω follows T_d and τ_ctrl ≈ effort + M0 (T_d − Ω).

The control period is the bag's mean header-stamp spacing; a bag with a stamp more than 0.1
period off that uniform grid (a dropped or late message) is refused, not resampled. The gains are
those `sim` uses at that period (sidecar, then --config [controller] and [operating_range]).
Refused in one line (exit 2), before any file is written: a file that is not an MCAP, no
JointState topic, joint names that do not match the URDF's (the missing and extra ones named;
locked joints may be in the bag and are not used), an empty or NaN position, velocity or effort,
fewer than 2 samples, uneven stamps.""")
    _add_target(openloop)
    openloop.add_argument("bag", type=Path, metavar="BAG.mcap", help="a ROS 2 MCAP bag with sensor_msgs/JointState")
    openloop.add_argument("--controller", default="fdo-ntsmc", help="controller name (default fdo-ntsmc)")
    openloop.add_argument("--topic", default=None, metavar="TOPIC",
                          help="the JointState topic (default: the only one, or /joint_states among several)")
    openloop.add_argument("--reference", default="recorded", metavar="recorded|TOPIC",
                          help="the reference: the recording itself (default) or a JointState topic of the bag")
    openloop.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                          help="[controller] gain overrides and [operating_range]")
    openloop.add_argument("--rule-base", default=None, help="FDO rule base: full-state or per-joint")
    openloop.add_argument("--log-dir", type=Path, default=DEFAULT_LOG_DIR, metavar="DIR",
                          help="folder for the .mcap record and .rrd view (default: logs)")
    add_json_argument(openloop)
    openloop.set_defaults(run=command_openloop)

    add_commands(commands)
    from .campaigns.commands import (
        add_commands as add_campaign_commands,  # imports nothing heavy
    )

    add_campaign_commands(commands, _add_target, _add_plant_options)
    return parser


def _show_note(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"fdo-pin: note: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    warnings.showwarning = _show_note  # library warnings reach the user as one line
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.run(args)
        sys.stdout.flush()  # here, not at exit, so that a closed pipe is seen below
        return status
    except BrokenPipeError:  # `fdo-pin report LOG | head -1`: the reader has gone, say nothing
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the exit-time flush must not fail
        return EXIT_BROKEN_PIPE
    except OutputError as error:  # a full disk: nothing half-written left, said in one line
        print(f"fdo-pin: {error}", file=sys.stderr)
        return EXIT_FAILED
    except FdoPinError as error:
        print(f"fdo-pin: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RunStopped as stopped:  # the run diverged: its log is closed and marked as stopped
        print(f"fdo-pin: run stopped: {stopped}", file=sys.stderr)
        if getattr(args, "json", False):  # still one strict JSON document on stdout
            emit(True, getattr(stopped, "document", {"stopped": str(stopped)}), "")
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("fdo-pin: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
