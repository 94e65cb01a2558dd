"""fdo-pin: fuzzy-disturbance-observer NTSMC for any URDF arm.

Pipeline (one direction): URDF -> :mod:`fdo_pin.model.robot` (Pinocchio model, validated)
-> :mod:`fdo_pin.model.dynamics` (CasADi SX transcription of Pinocchio's algorithms)
-> controllers -> generated C code, with the closed loop simulated against a
Pinocchio plant and logged to MCAP and rerun. The method: docs/method.md.

The functions users call, importable from here (each is loaded on first use, so ``import fdo_pin``
alone stays cheap; the full docstring is the function's own). Bad arguments raise
:class:`FdoPinError` naming the argument.

load_robot(target, lock=None, chain=None) -> Robot
    Load and validate a URDF path or a name of ``fdo-pin robots``, with its sidecar TOML; ``lock``
    maps joint names to fixed values (rad or m), ``chain = (base_link, tip_link)`` keeps one arm
    of a bigger robot.
dynamics_functions(robot, forward_dynamics_method=None, name_prefix="") -> Dynamics
    CasADi Functions of the nominal model: ``M(q)``, ``C(q, v)``, ``g(q)``, ``nle(q, v)``,
    ``rnea(q, v, a)``, ``ddq(q, v, tau)`` (SI units, joint order of ``robot.joint_names``).
build_controller(robot, name, rule_base=None, function_name=None, command_delay=0) -> Controller
    The controller ``name`` (``fdo-ntsmc``, ``ntsmc``, ``fdo-pd``, ``ndo-ntsmc``,
    ``ndo-adaptive-ntsmc``, ``pd``, ``computed-torque``) as one CasADi step
    ``step(q, v, q_ref, v_ref, a_ref, state, params) -> (tau, state_next, diagnostics, status)``.
controller_values(robot, controller, control_period, overrides=None, source="config", where=None, hardware=None) -> dict
    The controller's gains at ``control_period`` (s): defaults designed for the robot and its
    drive, then the sidecar's ``[controller]``, then ``overrides``; validated. Pack them for the
    step with ``controller.layout.pack(values)``.
make_scenario(robot, name, friction_scale=1.0, seed=0) -> Scenario
    A scenario sized to the arm: ``paper``, ``paper-mismatch``, ``stress``, ``hold``,
    ``section7`` or ``random`` (one run per ``seed``).
run(robot, controller_name, scenario, overrides=None, ..., plant=None) -> RunOutcome
    Simulate one controller on one scenario (the default plant is the compiled native loop where
    a C compiler exists) and summarize it: ``outcome.summary`` is the ``fdo-pin sim --json``
    document. (:func:`fdo_pin.experiment.run`.)
RunSpec(robot, controller, overrides={}, source="config", where=None, hardware=Hardware(), plant="native", ...)
    What a run is made of but its scenario (robot, controller, gains, drive, plant, step backend),
    each field checked when it is made; what ``sim``, ``check``, ``sweep``, ``tune`` and
    ``codegen`` build their runs from.
resolve_run(spec, control_period) -> ResolvedRun
    The spec resolved for one control period (s): the robot, the controller built with its C prefix
    and the drive's command delay, its checked gains; built once per process and reused.
run_resolved(resolved, scenario, sinks=(), ...) -> RunOutcome
    Simulate a resolved run on a scenario (at its period, on its spec's drive), as :func:`run` does.
simulate(nominal, controller, values, scenario, sinks, ..., plant="pinocchio") -> float
    The closed loop itself, with a built controller and checked gains, writing every sample to
    ``sinks``; returns the wall time (s).
open_run_log(folder, robot_name, controller, rrd=True) -> RunLog
    A fresh ``.mcap`` (and ``.rrd``) run log in ``folder``; pass ``run_log.sinks`` to :func:`run`
    or :func:`simulate`.
read_run_log(path) -> RunRecord
    Read a run log (``.mcap``) back: metadata, samples, status, checked field by field.
load_config(path) -> RunConfig
    Parse a ``--config FILE.toml`` (``[controller]``, ``[scenario]``, ``[operating_range]``,
    ``[hardware]``) as the command line does; ``None`` gives an empty config.
Hardware(...)
    The drive between the controller and the joints (latency, feedback period, encoder, velocity
    filter, current loop, flexible joints, torque noise); ``Hardware()`` is the ideal drive.
parse_hardware(table, source) -> Hardware
    Validate a ``[hardware]`` table.
write_deployment(robot, controller_names, folder, force=False, ...) -> list[Path]
    The ``fdo-pin codegen`` folder: C99, the C++17 class, Makefile and CMake project.
FdoPinError(source, problem), FdoPinWarning
    The one-line refusal naming its input, and the one-line note.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# name -> the module that defines it (imported on first use: PEP 562)
_API = {
    "load_robot": "fdo_pin.model.robot",
    "dynamics_functions": "fdo_pin.model.dynamics",
    "build_controller": "fdo_pin.control.controllers",
    "controller_values": "fdo_pin.control.gains",
    "make_scenario": "fdo_pin.sim.scenarios",
    "run": "fdo_pin.experiment",
    "RunSpec": "fdo_pin.sim.runspec",
    "resolve_run": "fdo_pin.sim.runspec",
    "run_resolved": "fdo_pin.experiment",
    "simulate": "fdo_pin.sim.simulate",
    "open_run_log": "fdo_pin.runlog.log_files",
    "read_run_log": "fdo_pin.runlog.reader",
    "load_config": "fdo_pin.config",
    "Hardware": "fdo_pin.model.hardware",
    "parse_hardware": "fdo_pin.model.hardware",
    "write_deployment": "fdo_pin.deploy.bundle",
    "FdoPinError": "fdo_pin.errors",
    "FdoPinWarning": "fdo_pin.errors",
}

__all__ = [*_API, "__version__"]


def __getattr__(name: str) -> object:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'fdo_pin' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
