"""The ``fdo-pin`` command line: each subcommand validates its input here, at the edge.

Bad input prints one line ``fdo-pin: <input>: <problem>`` to stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from .catalog import CATALOG
from .errors import FdoPinError
from .robot import Robot, load_robot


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
        **({} if required else {"default": None}),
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fdo-pin", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    robots = commands.add_parser("robots", help="list robots known by name")
    robots.set_defaults(run=command_robots)

    info = commands.add_parser("info", help="describe a robot and its symbolic dynamics")
    _add_target(info)
    info.set_defaults(run=command_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except FdoPinError as error:
        print(f"fdo-pin: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fdo-pin: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
