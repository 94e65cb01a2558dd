"""The ``fdo-pin`` command line: each subcommand validates its input here, at the edge.

Bad input prints one line ``fdo-pin: <input>: <problem>`` to stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from .catalog import CATALOG, DEFAULT_TARGET
from .errors import FdoPinError
from .robot import Robot, load_robot
from .runlog.commands import add_commands, add_log_arguments, run_log_for
from .simulate import RunStopped


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit status 2), not usage + error."""

    def error(self, message: str):
        self.exit(2, f"fdo-pin: {message} (see `{self.prog} --help`)\n")


def _parse_lock(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value) if sep else 0.0
    except ValueError:
        raise argparse.ArgumentTypeError(f"--lock {text!r}: expected NAME or NAME=VALUE") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"--lock {text!r}: value must be finite")
    return name, number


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


def _load(args: argparse.Namespace, target: str) -> Robot:
    return load_robot(target, lock=dict(args.lock))


def _format_limit(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:g}"


def command_robots(args: argparse.Namespace) -> int:
    """List the robots known by name with their DOF."""
    print(f"{'name':<28} {'dof':>3}  urdf")
    for name, entry in CATALOG.items():
        try:
            dof = str(load_robot(name).dof)
        except FdoPinError as error:
            dof = f"unavailable ({error.problem})"
        print(f"{name:<28} {dof:>3}  {entry.urdf_path}")
    return 0


def command_info(args: argparse.Namespace) -> int:
    """Describe a robot: joints, limits, masses, armature and symbolic function sizes."""
    from .dynamics import dynamics_functions

    robot = _load(args, args.target)
    model = robot.model
    print(f"robot {robot.name}: {robot.urdf_path}")
    print(f"sidecar: {robot.sidecar_path or 'none'}")
    print(f"nq = {model.nq} (Pinocchio), nv = {model.nv}, fdo-pin coordinates n = {robot.dof}")
    if robot.locked:
        print("locked: " + ", ".join(f"{k} = {v:g}" for k, v in robot.locked.items()))
    header = (
        f"{'joint':<28} {'type':<10} {'lower':>9} {'upper':>9} {'vel lim':>8} {'effort':>8} "
        f"{'armature':>9} {'viscous':>8} {'coulomb':>8} {'mass kg':>8}"
    )
    print(header)
    masses = robot.link_masses
    for i, name in enumerate(robot.joint_names):
        print(
            f"{name:<28} {robot.joint_kinds[i]:<10} {_format_limit(robot.position_lower[i]):>9} "
            f"{_format_limit(robot.position_upper[i]):>9} {_format_limit(robot.velocity_limit[i]):>8} "
            f"{_format_limit(robot.effort_limit[i]):>8} {robot.armature[i]:>9g} {robot.viscous_friction[i]:>8g} "
            f"{robot.coulomb_friction[i]:>8g} {masses[name]:>8.4g}"
        )
    print(f"total moving mass: {sum(masses.values()):.4g} kg")
    dynamics = dynamics_functions(robot)
    counts = dynamics.instruction_counts()
    print("CasADi SX instructions: " + ", ".join(f"{name} {count}" for name, count in counts.items()))
    print(f"forward dynamics (ddq) by: {dynamics.forward_dynamics_method}")
    return 0


def _positive_seconds(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise FdoPinError(name, f"must be a positive number of seconds, got {value!r}")


def _runner(args: argparse.Namespace):
    """A function (robot, controller, scenario) -> RunOutcome, logging each run as asked."""
    from .codegen import controller_prefix
    from .compile import BACKENDS, step_for_backend
    from .simulate import choose_plant
    from .controllers import build_controller
    from .experiment import run

    if args.backend not in BACKENDS:
        raise FdoPinError(args.backend, f"unknown backend; choose from {', '.join(BACKENDS)}")
    plant, plant_note = choose_plant(args.plant)
    if plant_note:
        print(f"fdo-pin: {plant_note}", file=sys.stderr)

    def run_one(robot: Robot, controller_name: str, scenario, overrides=None, source="config"):
        controller = build_controller(robot, controller_name, args.rule_base,  # built once, for both backends
                                      function_name=controller_prefix(robot, controller_name))
        step, backend = None, "compiled"
        if plant != "native":  # the native loop runs the compiled step itself
            step, backend, note = step_for_backend(robot, controller, args.backend)
            if note:
                print(f"fdo-pin: {note}", file=sys.stderr)
        with run_log_for(args, robot.name, controller_name) as log, _progress(f"{robot.name} {controller_name}") as progress:
            outcome = run(robot, controller_name, scenario, overrides, source, sinks=log.sinks,
                          step_function=step, backend=backend, controller=controller, plant=plant,
                          progress=progress)
        outcome.summary["log"] = log.paths()
        outcome.summary["backend"] = backend
        outcome.summary["plant"] = plant
        return outcome

    return run_one


PROGRESS_DELAY_S = 2.0  # a run shorter than this shows no progress bar


@contextlib.contextmanager
def _progress(label: str):
    """A progress callback for :func:`fdo_pin.simulate.simulate`: a bar on stderr (tqdm) that appears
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
    lines.append(f"saturated fraction: {summary['saturated_fraction']:.4f}")
    log = summary.get("log")
    lines.append(f"log: {log['mcap']} (record), {log['rrd']} (view)" if log else "log: none (--no-log)")
    return "\n".join(lines)


def command_sim(args: argparse.Namespace) -> int:
    """Simulate one controller on one scenario and print its summary."""
    from .experiment import load_config
    from .scenarios import SCENARIOS, make_scenario, override_scenario
    from .controllers import REGISTRY

    if args.controller not in REGISTRY:
        raise FdoPinError(args.controller, f"unknown controller; choose from {', '.join(REGISTRY)}")
    if args.scenario not in SCENARIOS:
        raise FdoPinError(args.scenario, f"unknown scenario; choose from {', '.join(SCENARIOS)}")
    _positive_seconds("--duration", args.duration)
    config = load_config(args.config)
    robot = _load(args, args.target or str(DEFAULT_TARGET))
    scenario = make_scenario(robot, args.scenario)
    settings = dict(config.scenario)
    if args.duration is not None:
        settings["duration"] = args.duration
    scenario = override_scenario(scenario, settings, config.path or "--duration")
    outcome = _runner(args)(robot, args.controller, scenario, config.controller, config.path or "config")
    summary = outcome.summary
    print(json.dumps(summary, indent=2) if args.json else _format_summary(summary))
    return 0


def command_paper(args: argparse.Namespace) -> int:
    """Reproduce Sections 6 and 7 and print them beside the paper's numbers."""
    from .paper import format_report, section6, section7

    run_one = _runner(args)
    result = {"section6": section6(run_one), "section7": section7(run_one)}
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    return 0


def command_codegen(args: argparse.Namespace) -> int:
    """Write self-contained C99 for a robot's dynamics and controllers, with build files."""
    from .deploy import write_deployment

    robot = _load(args, args.target)
    written = write_deployment(robot, args.controller or ["fdo-ntsmc"], args.output, force=args.force,
                               rule_base=args.rule_base)
    for path in written:
        print(path)
    return 0


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", default="native", help="native (the whole loop compiled; the default where a C "
                        "compiler is found, else pinocchio), pinocchio (the Python reference), mujoco (needs the "
                        "[mujoco] extra)")
    parser.add_argument("--backend", default="auto", help="controller step of the pinocchio and mujoco plants: auto "
                        "(compiled if a C compiler is found), compiled, casadi")
    parser.add_argument("--rule-base", default=None, help="FDO rule base: full-state or per-joint "
                        "(default: full-state up to 2 joints)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_log_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog="fdo-pin", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineArgumentParser)

    robots = commands.add_parser("robots", help="list robots known by name")
    robots.set_defaults(run=command_robots)

    info = commands.add_parser("info", help="describe a robot and its symbolic dynamics")
    _add_target(info)
    info.set_defaults(run=command_info)

    sim = commands.add_parser("sim", help="simulate a controller in closed loop (default: the paper's arm)")
    _add_target(sim, required=False)
    sim.add_argument("--controller", default="fdo-ntsmc", help="controller name (default fdo-ntsmc)")
    sim.add_argument("--scenario", default="paper", help="paper, paper-mismatch, stress, hold, section7")
    sim.add_argument("--duration", type=float, default=None, metavar="S", help="simulated seconds")
    sim.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                     help="[controller] gain overrides and [scenario] settings")
    _add_run_options(sim)
    sim.set_defaults(run=command_sim)

    paper = commands.add_parser("paper", help="reproduce the paper's Section 6 table and Section 7 experiment")
    _add_run_options(paper)
    paper.set_defaults(run=command_paper)

    codegen = commands.add_parser("codegen", help="generate C99 for deployment")
    _add_target(codegen)
    codegen.add_argument("-o", "--output", type=Path, required=True, metavar="DIR", help="output folder")
    codegen.add_argument("--controller", action="append", default=None, metavar="NAME",
                         help="controller to generate (repeatable; default fdo-ntsmc)")
    codegen.add_argument("--rule-base", default=None, help="FDO rule base: full-state or per-joint")
    codegen.add_argument("--force", action="store_true", help="write into a non-empty output folder")
    codegen.set_defaults(run=command_codegen)

    add_commands(commands)
    return parser


def _show_note(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"fdo-pin: note: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    warnings.showwarning = _show_note  # library warnings reach the user as one line
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except FdoPinError as error:
        print(f"fdo-pin: {error}", file=sys.stderr)
        return 2
    except RunStopped as stopped:  # the run diverged: its log is closed and marked as stopped
        print(f"fdo-pin: run stopped: {stopped}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("fdo-pin: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
