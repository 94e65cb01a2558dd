"""One run spec: the robot, the controller, its gains, the plant, the drive and the controller's step,
resolved once and used by ``sim``, ``check``, ``sweep``, ``tune``, ``codegen`` and
:func:`fdo_pin.experiment.run`.

A :class:`RunSpec` is checked field by field when it is made (a bad field is refused naming it) and
trusted after. :func:`resolve_run` turns it, for a control period h, into a :class:`ResolvedRun`:

* the robot: the spec's own, or loaded from its :class:`RobotSource` (once per process);
* the controller, built with its C symbol prefix (:func:`fdo_pin.deploy.codegen.controller_prefix`)
  and the drive's command delay d (:func:`fdo_pin.control.design.command_delay`, samples at h);
* its gains at h on the drive: the defaults designed over the operating range, then the sidecar's
  ``[controller]``, then the spec's (:func:`fdo_pin.control.gains.controller_values`), checked;
* on first use, the step of the Python plants (:func:`fdo_pin.deploy.compile.step_for_backend`;
  the native loop runs its own compiled step).

A process keeps what depends on the spec alone: the robot of a source, the controller of each
(robot, controller, rule base, d), its step, and the gains of each (spec, h). A sweep worker thus
builds the controller, loads its compiled library and designs the gains once for all the runs it
is given, whatever their seeds draw.
"""

from __future__ import annotations

import functools
import hashlib
import pickle
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ..control import gains
from ..control.controllers import Controller, build_controller, controller_spec
from ..control.design import OperatingRange, command_delay
from ..control.fuzzy import RULE_BASES
from ..control.gains import require_controller_for, require_values_for
from ..deploy.codegen import controller_prefix
from ..deploy.compile import check_backend, step_for_backend
from ..errors import FdoPinError
from ..model.catalog import CATALOG
from ..model.hardware import Hardware
from ..model.robot import Robot, load_robot, require_robot
from ..model.sidecar import sidecar_path_for
from .simulate import PLANTS, StepFunction

KEPT = 64  # gain sets, and steps, a process keeps (a sweep needs one per controller, period and drive)


@dataclass(frozen=True)
class RobotSource:
    """How another process loads the robot: a catalog ``target`` (or a URDF path on a shared file
    system), or a URDF's file name with its bytes (and its sidecar's), plus the locks and chain the
    user gave."""

    target: str
    lock: tuple[tuple[str, float], ...] = ()
    chain: tuple[str, str] | None = None
    urdf: bytes | None = None  # None: ``target`` is loaded as given
    sidecar: bytes | None = None

    @staticmethod
    def of(target: str, robot: Robot, lock: Mapping[str, float], chain: tuple[str, str] | None) -> RobotSource:
        """The source of ``robot``, loaded here from ``target`` with ``lock`` and ``chain``: a
        catalog name as it is, a URDF as its own bytes (so a worker needs no shared file system)."""
        if target in CATALOG:
            return RobotSource(target, tuple(lock.items()), chain)
        sidecar = robot.sidecar_path.read_bytes() if robot.sidecar_path is not None else None
        return RobotSource(robot.urdf_path.name, tuple(lock.items()), chain, robot.urdf_path.read_bytes(), sidecar)

    def load(self) -> Robot:
        """The robot; a URDF that travelled as bytes is written once per process under the temporary
        folder, in a folder named by its content's sha256 (its sidecar beside it)."""
        if self.urdf is None:
            return load_robot(self.target, lock=dict(self.lock), chain=self.chain)
        digest = hashlib.sha256(self.urdf + b"\0" + (self.sidecar or b"")).hexdigest()[:24]
        path = Path(tempfile.gettempdir()) / "fdo-pin-robots" / digest / self.target
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            if self.sidecar is not None:
                sidecar_path_for(path).write_bytes(self.sidecar)
            path.write_bytes(self.urdf)
        return load_robot(path, lock=dict(self.lock), chain=self.chain)


@dataclass(frozen=True)
class RunSpec:
    """What a run is made of but its scenario: robot, controller, gains, drive, plant and step.

    ``robot`` is a loaded :class:`~fdo_pin.model.robot.Robot`, or a :class:`RobotSource` for a
    spec sent to another process. ``overrides`` is a ``[controller]`` table
    (:mod:`fdo_pin.control.gains`) over the defaults and the sidecar's, named ``source`` in a
    refusal; ``where`` the operating range the defaults are sized over (None: the joints' full
    range); ``hardware`` the drive (:mod:`fdo_pin.model.hardware`; the default is the ideal one, a
    config's is :meth:`fdo_pin.config.RunConfig.hardware_for`). ``plant`` is the plant the run uses
    (:data:`fdo_pin.sim.simulate.PLANTS`; :func:`fdo_pin.sim.simulate.choose_plant` picks it),
    ``backend`` the controller step asked for on the Python plants (``auto``, ``compiled``,
    ``casadi``), ``rule_base`` the FDO's. Every field is checked here, except the gains of
    ``overrides``, which need the robot and the period: :func:`resolve_run` checks them.
    """

    robot: Robot | RobotSource
    controller: str
    overrides: Mapping = field(default_factory=dict)
    source: str | Path = "config"
    where: OperatingRange | None = None
    hardware: Hardware = Hardware()
    plant: str = "native"
    backend: str = "compiled"
    rule_base: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.robot, RobotSource):
            require_robot(self.robot)
        controller_spec(self.controller)
        if self.where is not None and not isinstance(self.where, OperatingRange):
            raise FdoPinError("where", f"must be an OperatingRange (see operating_range), got "
                                       f"{type(self.where).__name__}")
        if not isinstance(self.hardware, Hardware):
            raise FdoPinError("hardware", f"must be a Hardware (see parse_hardware), got "
                                          f"{type(self.hardware).__name__}")
        if self.plant not in PLANTS:
            raise FdoPinError(self.plant, f"unknown plant; choose from {', '.join(PLANTS)}")
        check_backend(self.backend)
        if self.rule_base is not None and self.rule_base not in RULE_BASES:
            raise FdoPinError(self.rule_base, f"unknown rule base; choose from {', '.join(RULE_BASES)}")


@dataclass(frozen=True)
class ResolvedRun:
    """A :class:`RunSpec` resolved for one control period (:func:`resolve_run`): what a run needs
    but its scenario, whose period must be ``control_period`` and whose drive the spec's."""

    spec: RunSpec
    robot: Robot
    controller: Controller
    values: dict  # the controller's checked gains at control_period on the spec's drive
    control_period: float  # s

    @property
    def step(self) -> tuple[StepFunction | None, str, str | None]:
        """``(step function or None for the CasADi VM, backend used, note)`` of the Python plants
        (:func:`fdo_pin.deploy.compile.step_for_backend`; compiled or loaded from the cache on first
        use, once per process); ``(None, "compiled", None)`` on the native plant, whose loop
        runs the compiled step itself."""
        if self.spec.plant == "native":
            return None, "compiled", None
        return _step(self.robot, self.controller, self.spec.backend)


def loaded_robot(robot: Robot | RobotSource) -> Robot:
    """The robot of a spec: ``robot`` itself, or loaded from its source (once per process)."""
    return robot if isinstance(robot, Robot) else _load(robot)


def resolve_run(spec: RunSpec, control_period: float, controller: Controller | None = None,
                values: Mapping | None = None) -> ResolvedRun:
    """Resolve a run spec for one control period.

    Parameters:
        spec: the run spec (:class:`RunSpec`)
        control_period: the control period h of the runs (s)
        controller: a controller already built for the spec's robot and named as the spec's, used
            in place of building it (default: built with its C prefix and the drive's command delay at h)
        values: gains already checked for that controller at h, used in place of designing them

    Returns the :class:`ResolvedRun`. The gains are refused here (naming ``spec.source`` or the
    sidecar) before anything runs; a process designs the gains of one (spec, h) once, and builds the
    controller of one (robot, name, rule base, delay) once, for every later call.
    """
    robot = loaded_robot(spec.robot)
    built = controller is None
    if built:
        controller = _controller(robot, spec.controller, spec.rule_base,
                                 command_delay(robot, control_period, spec.hardware))
    elif require_controller_for(robot, controller).name != spec.controller:
        raise FdoPinError("controller", f"is {controller.name}, not {spec.controller}")
    if values is not None:
        require_values_for(robot, controller, values, control_period)
    elif built:
        values = _designed(spec, robot, controller, control_period)
    else:  # a caller's controller: its gains are designed for it, not kept
        values = gains.controller_values(robot, controller, control_period, spec.overrides, spec.source, spec.where,
                                         spec.hardware)
    return ResolvedRun(spec, robot, controller, dict(values), control_period)


@functools.lru_cache(maxsize=16)
def _load(source: RobotSource) -> Robot:
    return source.load()


@functools.lru_cache(maxsize=32)
def _controller(robot: Robot, name: str, rule_base: str | None, delay: int) -> Controller:
    """The controller ``name`` on ``robot`` (a Robot compares by identity) with its C prefix."""
    return build_controller(robot, name, rule_base, function_name=controller_prefix(robot, name),
                            command_delay=delay)


_STEPS: dict[tuple[int, str], tuple] = {}  # (id(controller), backend) -> (controller, step, backend used, note)


def _step(robot: Robot, controller: Controller, backend: str) -> tuple[StepFunction | None, str, str | None]:
    key = (id(controller), backend)
    if key not in _STEPS:  # the entry holds its controller, so no other controller can take its id
        if len(_STEPS) >= KEPT:
            _STEPS.clear()
        _STEPS[key] = (controller, *step_for_backend(robot, controller, backend))
    return _STEPS[key][1:]


_DESIGNS: dict[tuple, dict] = {}  # (robot, the spec's gain tables, h, drive) -> gains


def _designed(spec: RunSpec, robot: Robot, controller: Controller, control_period: float) -> dict:
    """The gains of ``spec`` at ``control_period`` for ``controller`` (the one built here for the
    spec: the key determines it), designed once per process."""
    if not isinstance(spec.overrides, Mapping):  # refused by controller_values, naming the source
        return gains.controller_values(robot, controller, control_period, spec.overrides, spec.source)
    tables = pickle.dumps((spec.controller, spec.rule_base, dict(spec.overrides), str(spec.source), spec.where))
    key = (spec.robot, hashlib.sha256(tables).digest(), control_period, spec.hardware)
    values = _DESIGNS.get(key)
    if values is None:
        values = gains.controller_values(robot, controller, control_period, spec.overrides, spec.source, spec.where,
                                         spec.hardware)
        if len(_DESIGNS) >= KEPT:
            _DESIGNS.clear()
        _DESIGNS[key] = values
    return values


def clear_caches() -> None:
    """Forget every robot, controller, step and gain set this process kept (:func:`resolve_run`)."""
    _load.cache_clear()
    _controller.cache_clear()
    _STEPS.clear()
    _DESIGNS.clear()


__all__ = ["RobotSource", "RunSpec", "ResolvedRun", "clear_caches", "loaded_robot", "resolve_run"]
