"""Where a run's log goes: the folder checked up front, a fresh pair of file names, the sinks.

``open_run_log(folder, robot, controller)`` is called before any simulation work. It creates the
folder if needed and refuses, with one line, a folder that cannot hold a log (a file in the way,
permission denied, less than :data:`MIN_FREE_BYTES` free). It then creates
``<folder>/<UTC time>_<robot>_<controller>.mcap`` and the ``.rrd`` beside it with exclusive creation:
an existing log is never overwritten; when the name is taken a suffix ``-2``, ``-3``, ... is added.

Use the returned :class:`RunLog` as a context manager around the run: a log whose sink never began
(the run failed validation first) is removed; one that began but was not ended is ended
``incomplete``.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType

from ..errors import FdoPinError
from .batching import BatchingSink
from .mcap_log import McapWriter
from .rerun_log import RerunWriter

MIN_FREE_BYTES = 64 * 2**20
_UNSAFE_IN_NAMES = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass
class RunLog:
    """One run's log files and the sinks that write them (pass ``sinks`` to ``experiment.run``)."""

    mcap_path: Path | None
    rrd_path: Path | None
    sinks: list[BatchingSink] = field(default_factory=list)

    def paths(self) -> dict[str, str | None] | None:
        """``{"mcap": path, "rrd": path or None}`` for a run's JSON summary; ``None`` when not logging."""
        if self.mcap_path is None:
            return None
        return {"mcap": str(self.mcap_path), "rrd": None if self.rrd_path is None else str(self.rrd_path)}

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        for sink in self.sinks:
            if not sink.started:
                for writer in sink.writers:
                    writer.path.unlink(missing_ok=True)
            elif not sink.ended:
                sink.end(f"incomplete: {type(error).__name__ if error else 'not ended'}")


def no_run_log() -> RunLog:
    """The :class:`RunLog` of a run that is not logged (``--no-log``): no files, no sinks."""
    return RunLog(None, None)


def _folder_problem(folder: Path) -> str | None:
    """Why ``folder`` cannot be created or used, or ``None``."""
    for ancestor in [folder, *folder.parents]:
        if ancestor.exists():
            if not ancestor.is_dir():
                return "is not a folder" if ancestor == folder else f"cannot create the folder: {ancestor} is a file"
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        return f"cannot create the folder ({error.strerror or error})"
    free = shutil.disk_usage(folder).free
    if free < MIN_FREE_BYTES:
        return f"only {free / 2**20:.1f} MiB free; a run log needs at least {MIN_FREE_BYTES // 2**20} MiB"
    return None


def _reserve(paths: list[Path]) -> bool:
    """Create every path exclusively (empty); False if a name is taken. Nothing is left on failure."""
    created: list[Path] = []
    try:
        for path in paths:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
            created.append(path)
    except OSError as error:
        for path in created:
            path.unlink()
        if isinstance(error, FileExistsError):
            return False
        raise
    return True


def log_stem(robot_name: str, controller: str, when: datetime) -> str:
    """``<UTC time>_<robot>_<controller>``, e.g. ``20250101T120000Z_paper_2dof_fdo-ntsmc``."""
    stamp = when.astimezone(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return "_".join([stamp, _UNSAFE_IN_NAMES.sub("-", robot_name), _UNSAFE_IN_NAMES.sub("-", controller)])


def open_run_log(folder: Path, robot_name: str, controller: str, rrd: bool = True) -> RunLog:
    """Check ``folder``, create a fresh ``.mcap`` (and ``.rrd`` if ``rrd``) in it, return the sinks.

    Raises :class:`~fdo_pin.errors.FdoPinError` ``(folder, problem)`` if the folder is unusable.
    """
    folder = Path(folder)
    problem = _folder_problem(folder)
    if problem:
        raise FdoPinError(folder, problem)
    stem = log_stem(robot_name, controller, datetime.now(timezone.utc))
    suffixes = [".mcap", ".rrd"] if rrd else [".mcap"]
    attempt = 1
    while True:
        name = stem if attempt == 1 else f"{stem}-{attempt}"
        paths = [folder / f"{name}{suffix}" for suffix in suffixes]
        try:
            if _reserve(paths):
                break
        except OSError as error:
            raise FdoPinError(folder, f"cannot create a log file ({error.strerror or error})") from None
        attempt += 1
    writers = [McapWriter(paths[0])]
    if rrd:
        writers.append(RerunWriter(paths[1]))
    return RunLog(paths[0], paths[1] if rrd else None, [BatchingSink(*writers)])  # one copy of each sample
