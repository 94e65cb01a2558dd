"""One campaign run on a worker: (robot source, controller, gains, scenario, seed) -> a row of scalars.

Nothing large crosses the network. A task is a :class:`RunSpec` (the robot by catalog name, or a
URDF given by path as its own bytes and its sidecar's, so a worker needs no shared file system; the
controller's name; the ``[controller]`` gain table; the scenario) and an integer seed. It returns
:func:`run_row`'s dict of :data:`ROW_COLUMNS`: the seed, what the random scenario drew, and the
worst-joint figures of the run. A worker process loads the robot, builds the controller and loads
its compiled native loop once (:func:`prepared`), however many runs it is given. Runs travel in
batches (:func:`run_batch`): one task runs several seeds and publishes each row as it finishes, so a
batch costs the scheduler one task while its rows still arrive one by one.

Figures of a row (worst joint = the largest over the joints):

* ``rms_worst`` (rad): RMS tracking error over the scenario's window;
* ``max_abs_error_after_1s``, ``max_abs_error_steady`` (rad): max |e| for t ≥ 1 s (steady: outside
  20 ms after each disturbance edge);
* ``torque_hf_rms`` (N·m): RMS of τ minus its 20 ms moving average (chatter, :mod:`fdo_pin.sim.metrics`);
* ``chatter``: ``max_i torque_hf_rms_i / τ_max,i``, chatter relative to the effort limit
  (:data:`fdo_pin.control.design.UNLIMITED_EFFORT_NM` where a joint has none);
* ``saturated_fraction``: fraction of samples where any command exceeded its limit.

A run **fails** (``status = "failed"`` with a one-line ``message``) when it stops
(:class:`~fdo_pin.sim.simulate.RunStopped`: a non-finite state or torque), when its gains are refused
(:class:`~fdo_pin.errors.FdoPinError`), when it raises anything else, when a figure is not finite, or
when it diverged: worst-joint max |e| after 1 s above :data:`~fdo_pin.sim.metrics.DIVERGED_ERROR_RAD`
(the run summary's verdict ``diverged``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import math
import pickle
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control.design import UNLIMITED_EFFORT_NM
from ..errors import FdoPinError
from ..model.catalog import CATALOG
from ..model.robot import Robot, load_robot
from ..model.sidecar import sidecar_path_for
from ..sim.metrics import DIVERGED_ERROR_RAD

DRAWN_COLUMNS = ("segments", "last_link_scale", "friction_scale", "step_peak_nm", "step_start_s", "step_duration_s",
                 "initial_error_rad", "position_noise_std_rad", "velocity_noise_std_rad_s")
FIGURE_COLUMNS = ("rms_worst", "max_abs_error_after_1s", "max_abs_error_steady", "torque_hf_rms", "chatter",
                  "saturated_fraction")
ROW_COLUMNS = ("seed", "controller", "status", "message", *DRAWN_COLUMNS, *FIGURE_COLUMNS, "wall_time_s", "worker")
OK, FAILED = "ok", "failed"


@dataclass(frozen=True)
class RobotSource:
    """How a worker loads the robot: a catalog ``target``, or a URDF's file name with its bytes (and
    its sidecar's), plus the locks and chain the user gave."""

    target: str
    lock: tuple[tuple[str, float], ...] = ()
    chain: tuple[str, str] | None = None
    urdf: bytes | None = None  # None: ``target`` is a catalog name
    sidecar: bytes | None = None

    @staticmethod
    def of(target: str, robot: Robot, lock: Mapping[str, float], chain: tuple[str, str] | None) -> RobotSource:
        """The source of ``robot``, loaded here from ``target`` with ``lock`` and ``chain``."""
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
    """Everything about a campaign's runs but the seed (validated on the client before it is sent).

    ``overrides`` is a ``[controller]`` table (:mod:`fdo_pin.control.gains`) layered on the defaults;
    ``operating_range`` and ``scenario_settings`` are a config's ``[operating_range]`` and
    ``[scenario]`` tables, ``hardware`` its ``[hardware]`` table (over the sidecar's, key by key);
    ``source`` names where they came from in a refusal.
    """

    robot: RobotSource
    controller: str
    scenario: str = "random"
    overrides: Mapping = field(default_factory=dict)
    operating_range: Mapping = field(default_factory=dict)
    scenario_settings: Mapping = field(default_factory=dict)
    source: str = "config"
    plant: str = "native"
    backend: str = "compiled"
    rule_base: str | None = None
    hardware: Mapping = field(default_factory=dict)


@functools.lru_cache(maxsize=16)
def prepared(robot: RobotSource, controller_name: str, rule_base: str | None, plant: str, backend: str,
             command_delay: int = 0):
    """``(robot, controller, step function, backend)``, built once per worker process: the native
    loop's library (and the compiled step of the Python plants) is then loaded once, not per run."""
    from ..control.controllers import build_controller
    from ..deploy.codegen import controller_prefix
    from ..deploy.compile import step_for_backend

    loaded = robot.load()
    controller = build_controller(loaded, controller_name, rule_base,
                                  function_name=controller_prefix(loaded, controller_name), command_delay=command_delay)
    step, used = None, "compiled"
    if plant != "native":
        step, used, _ = step_for_backend(loaded, controller, backend)
    return loaded, controller, step, used


def build_scenario(spec: RunSpec, robot: Robot, seed: int):
    """The scenario of run ``seed`` (:func:`fdo_pin.sim.scenarios.make_scenario`, then the spec's
    ``[scenario]`` settings, on the spec's drive)."""
    from ..config import override_scenario
    from ..model.hardware import with_keys
    from ..sim.scenarios import make_scenario

    scenario = override_scenario(make_scenario(robot, spec.scenario, seed=seed), dict(spec.scenario_settings),
                                 spec.source)
    return dataclasses.replace(scenario, hardware=with_keys(robot.hardware, spec.hardware, spec.source))


def _worker_address() -> str:
    worker = _current_worker()
    return "local" if worker is None else worker.address


def figures(robot: Robot, summary: Mapping) -> dict[str, float]:
    """The worst-joint figures of a run summary (see the module docstring); NaN where a figure has
    no samples."""

    def worst(values) -> float:
        return math.nan if values is None or any(v is None for v in values) else float(np.max(values))

    effort = np.where(np.isfinite(robot.effort_limit), robot.effort_limit, UNLIMITED_EFFORT_NM)
    hf = summary["torque_hf_rms"]
    return {
        "rms_worst": worst(summary["rms"]),
        "max_abs_error_after_1s": worst(summary["max_abs_error_after_1s"]),
        "max_abs_error_steady": worst(summary["max_abs_error_steady"]),
        "torque_hf_rms": worst(hf),
        "chatter": math.nan if hf is None or None in hf else float(np.max(np.asarray(hf) / effort)),
        "saturated_fraction": float(summary["saturated_fraction"]),
    }


def failure(row: Mapping) -> str | None:
    """Why a finished run counts as failed (a figure not finite, or diverged), or None."""
    bad = [name for name in FIGURE_COLUMNS if not math.isfinite(row[name])]
    if bad:
        return f"figure(s) not finite: {', '.join(bad)}"
    if row["max_abs_error_after_1s"] > DIVERGED_ERROR_RAD:
        return (f"diverged: worst-joint max |e| after 1 s = {row['max_abs_error_after_1s']:.3g} rad "
                f"> {DIVERGED_ERROR_RAD:g} rad")
    return None


def empty_row(spec: RunSpec, seed: int) -> dict:
    """A row with every column, figures NaN (what a failure before or during the run leaves)."""
    row = dict.fromkeys(ROW_COLUMNS, math.nan)
    row.update(seed=int(seed), controller=spec.controller, status=OK, message="", worker=_worker_address())
    return row


def failed_row(spec: RunSpec, seed: int, message: str) -> dict:
    """The row of a run that failed with ``message``."""
    row = empty_row(spec, seed)
    row.update(status=FAILED, message=message)
    return row


def run_row(spec: RunSpec, seed: int) -> dict:
    """Run ``spec`` with ``seed`` and return its row (:data:`ROW_COLUMNS`); never raises for a run
    that fails (module docstring): the failure is the row."""
    from ..control.design import command_delay
    from ..experiment import run
    from ..sim.simulate import RunStopped

    started = time.perf_counter()
    row = empty_row(spec, seed)
    try:
        robot, controller, step, backend = prepared(spec.robot, spec.controller, spec.rule_base, spec.plant,
                                                    spec.backend)
        scenario = build_scenario(spec, robot, seed)
        delay = command_delay(robot, scenario.dt, scenario.hardware)
        if delay:  # the observer advances with the torque whose effect it sees (fdo_pin.control.design)
            robot, controller, step, backend = prepared(spec.robot, spec.controller, spec.rule_base, spec.plant,
                                                        spec.backend, delay)
        row.update({key: scenario.notes.get("drawn", {}).get(key, math.nan) for key in DRAWN_COLUMNS})
        values = _designed(spec, robot, controller, scenario)
        outcome = run(robot, spec.controller, scenario, step_function=step, backend=backend, controller=controller,
                      plant=spec.plant, values=values)
        row.update(figures(robot, outcome.summary))
        reason = failure(row)
        if reason:
            row.update(status=FAILED, message=reason)
    except (RunStopped, FdoPinError) as error:
        row.update(status=FAILED, message=str(error))
    except Exception as error:  # a run that raises is a recorded failure, never a lost row
        row.update(status=FAILED, message=f"{type(error).__name__}: {error}")
    row["wall_time_s"] = time.perf_counter() - started
    return row


_DESIGNS: dict[tuple, dict] = {}  # per worker process: the gains of each (spec, period, drive)


def _designed(spec: RunSpec, robot: Robot, controller, scenario) -> dict:
    """The gains of ``spec``'s runs (:func:`fdo_pin.control.gains.controller_values`: its
    ``[controller]`` table over the defaults designed for the scenario's period and drive over the
    spec's operating range), computed once per worker for every run that shares them: a random
    scenario draws the plant, never the period or the drive. A copy each time."""
    from ..control.design import operating_range
    from ..control.gains import controller_values

    key = (hashlib.sha256(pickle.dumps(spec)).digest(), scenario.dt, scenario.hardware)  # they decide the controller
    values = _DESIGNS.get(key)
    if values is None:
        values = controller_values(robot, controller, scenario.dt, spec.overrides, spec.source,
                                   operating_range(robot, spec.operating_range, spec.source), scenario.hardware)
        if len(_DESIGNS) >= 64:
            _DESIGNS.clear()
        _DESIGNS[key] = values
    return dict(values)


def run_batch(spec: RunSpec, seeds: Sequence[int], indexes: Sequence[int], topic: str | None = None,
              token: str = "") -> list[dict]:
    """:func:`run_row` for each seed of ``seeds``, in order; each row is also published as it
    finishes, ``[token, index, row]`` on the Dask event ``topic`` (when run by a worker and ``topic``
    is given), so the client has it before the batch ends. Returns the rows (the client takes a row
    from whichever comes first, and one that could not be published from the result)."""
    worker = _current_worker() if topic is not None else None
    rows = []
    for index, seed in zip(indexes, seeds):
        row = run_row(spec, seed)
        if worker is not None:
            with contextlib.suppress(TypeError):  # a value msgpack cannot carry: the row comes with the result
                worker.log_event(topic, [token, int(index), row])
        rows.append(row)
    return rows


def _current_worker():
    try:
        from distributed import get_worker

        return get_worker()
    except (ImportError, ValueError):  # not inside a Dask worker
        return None
