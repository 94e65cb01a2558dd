"""Replay a run in the rerun viewer, from its ``.rrd`` or from its MCAP record alone.

An MCAP is converted to the same ``.rrd`` a live run writes (:mod:`fdo_pin.runlog.rerun_log`): the
robot and its reference ghost from the attached URDF (written to a temporary folder; ``package://``
meshes found through :func:`fdo_pin.catalog.package_dirs`), posed by the logged q and q_ref, and
every logged quantity as a time series.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from ..errors import FdoPinError
from ..robot import load_robot
from .batching import batch_capacity, split_into_batches
from .reader import read_run_log
from .rerun_log import RerunWriter, RobotView


def mcap_to_rrd(mcap_path: Path, rrd_path: Path) -> None:
    """Convert the run log ``mcap_path`` into a new ``.rrd`` at ``rrd_path`` (never overwritten)."""
    record = read_run_log(mcap_path)
    run = record.run
    urdf = record.attachments.get(str(run["urdf_attachment"]))
    if urdf is None:
        raise FdoPinError(mcap_path, f"the URDF attachment {run['urdf_attachment']!r} is missing")
    with tempfile.TemporaryDirectory(prefix="fdo-pin-replay-") as folder:  # the logged robot, for the camera
        copy = Path(folder) / Path(str(run["urdf_path"])).name
        copy.write_bytes(urdf)
        robot = load_robot(copy, lock=dict(run["locked"]))
        view = RobotView.of_robot(robot, urdf_dir=Path(str(run["urdf_path"])).parent)
    view = dataclasses.replace(view, name=str(run["robot"]))
    try:
        os.close(os.open(rrd_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
    except FileExistsError:
        raise FdoPinError(rrd_path, "already exists; replay never overwrites a file") from None
    except OSError as error:
        raise FdoPinError(rrd_path, f"cannot create ({error.strerror or error})") from None
    writer = RerunWriter(rrd_path)
    try:
        writer.start(view, run)
        for batch in split_into_batches(record.stamps_ns, record.signals, batch_capacity(float(run["dt"]))):
            writer.write_batch(batch)
        writer.close(record.status)
    except BaseException:  # nothing half-written
        writer.close("incomplete: conversion failed")
        rrd_path.unlink(missing_ok=True)
        raise


def viewer_command(rrd_path: Path) -> list[str]:
    """The command that opens the rerun viewer (of the installed rerun-sdk) on ``rrd_path``."""
    return [sys.executable, "-m", "rerun_cli", str(rrd_path)]


def open_viewer(log_path: Path) -> int:
    """Open the viewer on a ``.rrd``, or on an ``.mcap`` converted to a temporary ``.rrd``; its exit status."""
    log_path = Path(log_path)
    if not log_path.is_file():
        raise FdoPinError(log_path, "no such file" if not log_path.exists() else "is not a file")
    if log_path.suffix == ".rrd":
        return subprocess.run(viewer_command(log_path), check=False).returncode
    if log_path.suffix != ".mcap":
        raise FdoPinError(log_path, "expected a .mcap or .rrd run log")
    with tempfile.TemporaryDirectory(prefix="fdo-pin-replay-") as folder:
        rrd_path = Path(folder) / f"{log_path.stem}.rrd"
        mcap_to_rrd(log_path, rrd_path)
        return subprocess.run(viewer_command(rrd_path), check=False).returncode
