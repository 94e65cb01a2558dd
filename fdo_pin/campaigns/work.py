"""One campaign run on a worker: (robot source, controller, gains, scenario, seed) -> a row of scalars.

Nothing large crosses the network. A task is a :class:`RunFamily` (a run spec,
:class:`~fdo_pin.sim.runspec.RunSpec`, whose robot is a :class:`~fdo_pin.sim.runspec.RobotSource`:
by catalog name, or a URDF given by path as its own bytes and its sidecar's, so a worker needs no
shared file system; and the scenario its seeds draw) and an integer seed. It returns
:func:`run_row`'s dict of :data:`ROW_COLUMNS`: the seed, what the random scenario drew, and the
worst-joint figures of the run. A worker process loads the robot, builds the controller, loads its
compiled native loop and designs the gains once (:func:`fdo_pin.sim.runspec.resolve_run`), however
many runs it is given. Runs travel in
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
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..control.design import UNLIMITED_EFFORT_NM
from ..errors import FdoPinError
from ..model.robot import Robot
from ..sim.metrics import DIVERGED_ERROR_RAD
from ..sim.runspec import RunSpec, loaded_robot, resolve_run
from ..sim.scenarios import Scenario

DRAWN_COLUMNS = ("segments", "last_link_scale", "friction_scale", "step_peak_nm", "step_start_s", "step_duration_s",
                 "initial_error_rad", "position_noise_std_rad", "velocity_noise_std_rad_s")
FIGURE_COLUMNS = ("rms_worst", "max_abs_error_after_1s", "max_abs_error_steady", "torque_hf_rms", "chatter",
                  "saturated_fraction")
ROW_COLUMNS = ("seed", "controller", "status", "message", *DRAWN_COLUMNS, *FIGURE_COLUMNS, "wall_time_s", "worker")
OK, FAILED = "ok", "failed"


@dataclass(frozen=True)
class RunFamily:
    """The runs of a campaign but their seeds: a run spec (validated on the client before it is
    sent; its robot a :class:`~fdo_pin.sim.runspec.RobotSource`) and the scenario each seed draws.

    ``scenario`` is a scenario name (:func:`fdo_pin.sim.scenarios.make_scenario`, the seed its
    ``seed``) and ``scenario_settings`` a config's ``[scenario]`` table over it, named
    ``spec.source`` in a refusal.
    """

    spec: RunSpec
    scenario: str = "random"
    scenario_settings: Mapping = field(default_factory=dict)


def build_scenario(family: RunFamily, robot: Robot, seed: int) -> Scenario:
    """The scenario of run ``seed`` (:func:`fdo_pin.sim.scenarios.make_scenario`, then the
    family's ``[scenario]`` settings, on the spec's drive)."""
    from ..config import override_scenario
    from ..sim.scenarios import make_scenario

    scenario = override_scenario(make_scenario(robot, family.scenario, seed=seed), dict(family.scenario_settings),
                                 family.spec.source)
    return dataclasses.replace(scenario, hardware=family.spec.hardware)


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


def empty_row(family: RunFamily, seed: int) -> dict:
    """A row with every column, figures NaN (what a failure before or during the run leaves)."""
    row = dict.fromkeys(ROW_COLUMNS, math.nan)
    row.update(seed=int(seed), controller=family.spec.controller, status=OK, message="", worker=_worker_address())
    return row


def failed_row(family: RunFamily, seed: int, message: str) -> dict:
    """The row of a run that failed with ``message``."""
    row = empty_row(family, seed)
    row.update(status=FAILED, message=message)
    return row


def run_row(family: RunFamily, seed: int) -> dict:
    """Run ``family`` with ``seed`` and return its row (:data:`ROW_COLUMNS`); never raises for a run
    that fails (module docstring): the failure is the row."""
    from ..experiment import run_resolved
    from ..sim.simulate import RunStopped

    started = time.perf_counter()
    row = empty_row(family, seed)
    try:
        scenario = build_scenario(family, loaded_robot(family.spec.robot), seed)
        row.update({key: scenario.notes.get("drawn", {}).get(key, math.nan) for key in DRAWN_COLUMNS})
        resolved = resolve_run(family.spec, scenario.dt)  # built and designed once per worker
        row.update(figures(resolved.robot, run_resolved(resolved, scenario).summary))
        reason = failure(row)
        if reason:
            row.update(status=FAILED, message=reason)
    except (RunStopped, FdoPinError) as error:
        row.update(status=FAILED, message=str(error))
    except Exception as error:  # a run that raises is a recorded failure, never a lost row
        row.update(status=FAILED, message=f"{type(error).__name__}: {error}")
    row["wall_time_s"] = time.perf_counter() - started
    return row


def run_batch(family: RunFamily, seeds: Sequence[int], indexes: Sequence[int], topic: str | None = None,
              token: str = "") -> list[dict]:
    """:func:`run_row` for each seed of ``seeds``, in order; each row is also published as it
    finishes, ``[token, index, row]`` on the Dask event ``topic`` (when run by a worker and ``topic``
    is given), so the client has it before the batch ends. Returns the rows (the client takes a row
    from whichever comes first, and one that could not be published from the result)."""
    worker = _current_worker() if topic is not None else None
    rows = []
    for index, seed in zip(indexes, seeds):
        row = run_row(family, seed)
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
