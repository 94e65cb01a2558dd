"""``fdo-pin codegen``: a folder a controls engineer can build and drop into a real-time loop.

:mod:`fdo_pin.deploy.codegen` generates the C functions; this module assembles the deliverable around them.

Writes the generated sources (:mod:`fdo_pin.deploy.codegen`; each API header states what its default
gains were designed for: the robot, the control period, the operating range and the drive),
``closed_loop_config.h`` (the robot's ``paper`` scenario: sin reference, friction, square wave, RK4
substeps, RMS window) and, from the templates in ``codegen/``, ``closed_loop.c``, ``Makefile`` and
``CMakeLists.txt`` (both build ``lib<robot>_fdo_pin.{a,so}``, :func:`library_name`; CMake also
installs the package ``<robot>_fdo_pin``), ``README.md`` and, per controller,
``<robot>_<controller>_controller.hpp`` (a header-only C++17 class over the C API, shaped as a
ros2_control controller). Everything is written to a scratch folder first and moved in at the end,
so a failure leaves nothing half-written; an existing non-empty folder is only written into with
``force``.
"""

from __future__ import annotations

import os
import shutil
import string
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .. import __version__
from ..control.design import OperatingRange, full_range
from ..errors import FdoPinError, OutputError
from ..model.catalog import package_data_dir
from ..model.hardware import Hardware
from ..model.robot import Robot
from ..sim.drive import resolve
from ..sim.plant import explicit_substeps
from ..sim.runspec import RunSpec, loaded_robot, resolve_run
from ..sim.scenarios import Scenario, make_scenario
from ..sim.trajectories import Sinusoid
from .codegen import (
    DefaultsDesign,
    GeneratedController,
    c_array_initializer,
    c_comment,
    c_identifier,
    generate_controller,
    generate_dynamics,
)

TEMPLATE_DIR = package_data_dir("fdo_pin.codegen_templates")  # the top-level codegen/ folder


def _check_output(folder: Path, force: bool) -> Path:
    """Refuse an unusable output folder; return the nearest existing folder (for scratch space)."""
    if folder.exists() and not folder.is_dir():
        raise FdoPinError(folder, "exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()) and not force:
        raise FdoPinError(folder, "folder is not empty (use --force to write into it)")
    parent = folder if folder.is_dir() else next(p for p in folder.parents if p.exists())
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise FdoPinError(folder, f"cannot write into {parent}")
    return parent


def closed_loop_config(robot: Robot, scenario: Scenario, substeps: int) -> str:
    """``closed_loop_config.h``: the example loop's settings, the same the Python sim uses."""
    if not isinstance(scenario.trajectory, Sinusoid) or len(scenario.external) != 1:
        raise FdoPinError(scenario.name, "the example closed loop needs a sin reference and one square wave")
    wave, trajectory = scenario.external[0], scenario.trajectory
    friction = scenario.friction
    zeros = np.zeros(robot.dof)
    values = {
        "CL_DT": repr(scenario.dt), "CL_STEPS": str(scenario.steps), "CL_DURATION": repr(scenario.duration),
        "CL_SUBSTEPS": str(substeps), "CL_Q0": c_array_initializer(scenario.q0), "CL_V0": c_array_initializer(scenario.v0),
        "CL_SIN_OFFSET": c_array_initializer(trajectory.offset), "CL_SIN_AMPLITUDE": c_array_initializer(trajectory.amplitude),
        "CL_SIN_FREQUENCY": repr(trajectory.frequency_rad_s),
        "CL_VISCOUS": c_array_initializer(friction.viscous if friction else zeros),
        "CL_COULOMB": c_array_initializer(friction.coulomb if friction else zeros),
        "CL_SMOOTHING": repr(friction.smoothing_velocity if friction else 1.0),
        "CL_WAVE_AMPLITUDE": c_array_initializer(wave.amplitude), "CL_WAVE_PERIOD": repr(wave.period),
        "CL_WAVE_DUTY": repr(wave.duty), "CL_WAVE_START": repr(wave.start),
        "CL_RMS_START": repr(scenario.rms_start), "CL_RMS_SAMPLES": str(scenario.rms_samples),
    }
    body = "\n".join(f"#define {key} {value}" for key, value in values.items())
    return (f"/* Settings of the example closed loop: fdo-pin's `{scenario.name}` scenario for {c_comment(robot.name)}. */\n"
            f"#ifndef CLOSED_LOOP_CONFIG_H\n#define CLOSED_LOOP_CONFIG_H\n{body}\n#endif\n")


def _render(template: str, mapping: dict[str, str]) -> str:
    return string.Template((TEMPLATE_DIR / template).read_text()).safe_substitute(mapping)


def cxx_class_name(prefix: str) -> str:
    """The C++ class of a controller prefix: ``paper_2dof_fdo_ntsmc`` -> ``Paper2dofFdoNtsmc``."""
    return "".join(part[:1].upper() + part[1:] for part in prefix.split("_") if part)


def library_name(robot: Robot) -> str:
    """The one library (``lib<name>.a``, ``lib<name>.so``) and CMake package both build files make:
    ``<robot>_fdo_pin``; it holds every generated controller."""
    return f"{c_identifier(robot.name)}_fdo_pin"


def _controller_mapping(robot: Robot, name: str, generated: GeneratedController) -> dict[str, str]:
    return {"ROBOT": c_identifier(robot.name), "CONTROLLER": name, "PREFIX": generated.prefix,
            "PREFIX_UPPER": generated.prefix.upper(), "CLASS": cxx_class_name(generated.prefix),
            "LIBRARY": library_name(robot)}


def defaults_design(spec: RunSpec, control_period: float) -> DefaultsDesign:
    """What the headers' default gains (those of ``spec``, :class:`fdo_pin.sim.runspec.RunSpec`, at
    ``control_period``) are sized for, in the words the headers print."""
    robot, where = loaded_robot(spec.robot), spec.where
    whole = full_range(robot)
    narrowed = where is not None and any(not np.array_equal(a, b) for a, b in zip(vars(where).values(),
                                                                                  vars(whole).values()))
    gains = "the design's defaults"
    for table, origin in ((robot.controller_defaults, robot.sidecar_path), (spec.overrides, spec.source)):
        if table:
            gains += f", then the [controller] table of {origin}"
    return DefaultsDesign(control_period, f"the [operating_range] of {spec.source}" if narrowed
                          else "the joints' full range", gains, spec.hardware)


def write_deployment(robot: Robot, controller_names: list[str], folder: Path, force: bool = False,
                     rule_base: str | None = None, overrides: Mapping | None = None, source: object = "config",
                     where: OperatingRange | None = None, hardware: Hardware | None = None) -> list[Path]:
    """Generate everything into ``folder``; return the files written. The headers' default gains are
    the robot's (sized over ``where``), then ``overrides`` (a ``[controller]`` table, :mod:`fdo_pin.control.gains`);
    ``hardware`` (default: the sidecar's) is the drive the headers name, checked against the robot first.
    Each controller is that of the run spec (:func:`fdo_pin.sim.runspec.resolve_run`) at the ``paper``
    scenario's period."""
    existing = _check_output(folder, force)
    scenario = make_scenario(robot, "paper")
    hardware = robot.hardware if hardware is None else hardware
    resolve(hardware, robot, scenario.dt, 1, scenario.seed)  # per-joint sizes, feedback period: refused now
    specs = [RunSpec(robot, name, {} if overrides is None else overrides, source, where, hardware, rule_base=rule_base)
             for name in dict.fromkeys(controller_names)]
    design = defaults_design(specs[0], scenario.dt)
    substeps = explicit_substeps(robot, scenario.friction, scenario.q0, scenario.dt)
    try:
        scratch = Path(tempfile.mkdtemp(prefix=".fdo-pin-codegen-", dir=existing))
    except OSError as error:
        raise FdoPinError(folder, f"cannot write here ({error.strerror})") from None
    written: list[Path] = []
    try:
        dynamics, paths = generate_dynamics(robot, scratch)
        generated: list[tuple[str, GeneratedController]] = []
        for spec in specs:
            resolved = resolve_run(spec, scenario.dt)
            defaults = resolved.controller.layout.pack(resolved.values)
            description, controller_paths = generate_controller(robot, resolved.controller, defaults, scratch, design)
            generated.append((spec.controller, description))
            paths += controller_paths
        for name, description in generated:
            header = scratch / f"{description.prefix}_controller.hpp"
            header.write_text(_render("controller.hpp.in", _controller_mapping(robot, name, description)))
            paths.append(header)
        ddq = dynamics.ddq
        mapping = {
            **_controller_mapping(robot, *generated[0]), "SUBSTEPS": str(substeps), "VERSION": __version__,
            "DYNAMICS_WORK": str(ddq.sz_w()), "DYNAMICS_IWORK": str(ddq.sz_iw()),
            "LIBRARY_SOURCES": " ".join(p.name for p in paths if p.suffix == ".c"),
            "HEADERS": " ".join(p.name for p in paths if p.suffix in (".h", ".hpp")),
            "CONTROLLERS": ", ".join(f"{name} (`{description.prefix}_step.h`)" for name, description in generated),
            "DOF": str(robot.dof), "JOINTS": ", ".join(f"`{joint}`" for joint in robot.joint_names),
            "CONTROL_PERIOD": repr(design.control_period), "OPERATING_RANGE": design.operating_range,
            "GAINS": design.gains, "DRIVE": design.drive.describe(),
        }
        (scratch / "closed_loop_config.h").write_text(closed_loop_config(robot, scenario, substeps))
        for template, name in (("closed_loop.c.in", "closed_loop.c"), ("Makefile.in", "Makefile"),
                               ("CMakeLists.txt.in", "CMakeLists.txt"), ("README.md.in", "README.md")):
            (scratch / name).write_text(_render(template, mapping))
        folder.mkdir(parents=True, exist_ok=True)
        for path in sorted(scratch.iterdir()):
            target = folder / path.name
            os.replace(path, target)
            written.append(target)
        return written
    except OSError as error:  # a full disk: the scratch folder goes, and any file already moved in
        for target in written:
            target.unlink(missing_ok=True)
        raise OutputError(folder, f"cannot write the generated code ({error.strerror or error}); "
                                  "nothing was written") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
