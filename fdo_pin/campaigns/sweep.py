"""``fdo-pin sweep``: N random runs per controller on Dask, and how robust each controller is.

Every controller gets the same seeds (``first_seed .. first_seed + N − 1``), so the columns of the
summary compare the controllers on the same draws of the random family
(:func:`fdo_pin.sim.scenarios.random_scenario`). For each controller and each figure of
:data:`SUMMARY_FIGURES` (worst joint of each run, :mod:`fdo_pin.campaigns.work`) over the runs that
did not fail: the median, the 95th percentile (linear interpolation between order statistics,
``numpy.percentile``) and the worst (largest). Failed runs are listed with their seed and message.

A run is **held** when it did not fail and its worst-joint max |e| after 1 s is within the tolerance
(``--tolerance``; by default the check battery's, 5 mrad × (h / 1 ms)² at the control period h,
:func:`fdo_pin.sim.metrics.tracking_tolerance`); the seeds of the runs not held are listed, and any
makes the exit status 1.

Rows go to ``NAME.partial.EXT`` beside ``--out`` as they arrive (:class:`RowWriter`: CSV, one line
flushed per run, or Parquet, a row group every :data:`PARQUET_ROW_GROUP` runs), moved to ``--out``
when every run is done; an interrupted sweep keeps what it finished under the partial name.
"""

from __future__ import annotations

import contextlib
import csv
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import FdoPinError, OutputError
from ..files import probe_folder
from .cluster import run_rows
from .results import check_new_file, create_new, partial_path, publish, taken
from .work import FAILED, ROW_COLUMNS, RunFamily

SUMMARY_FIGURES = (  # (row column, label, unit)
    ("rms_worst", "worst-joint RMS", "rad"),
    ("max_abs_error_after_1s", "worst-joint max |e| after 1 s", "rad"),
    ("torque_hf_rms", "worst-joint torque HF RMS", "N·m"),
    ("saturated_fraction", "saturated fraction", "-"),
)
STATISTICS = ("median", "p95", "worst")
PARQUET_ROW_GROUP = 256
OUT_SUFFIXES = (".parquet", ".csv")
LISTED_FAILURES = 20  # the text summary lists this many failed runs per controller (--json: all)


def statistics(values: Sequence[float]) -> dict[str, float | None]:
    """``{median, p95, worst}`` of ``values`` (worst = the largest; all None when empty)."""
    if len(values) == 0:
        return dict.fromkeys(STATISTICS)
    array = np.asarray(values, dtype=float)
    return {"median": float(np.median(array)), "p95": float(np.percentile(array, 95)), "worst": float(np.max(array))}


def check_out_path(path: Path | None) -> None:
    """Refuse an ``--out`` with an unknown suffix, or one :func:`check_new_file` refuses; checked
    before any run."""
    if path is None:
        return
    if path.suffix not in OUT_SUFFIXES:
        raise FdoPinError(path, f"--out must end in {' or '.join(OUT_SUFFIXES)}")
    check_new_file(path)


class RowWriter:
    """One row per run (column order :data:`ROW_COLUMNS`) into ``NAME.partial.EXT`` beside the
    CSV or Parquet ``path`` asked for, written as the rows arrive; :meth:`finish` closes it (a
    Parquet file is readable only then) and, for a complete sweep, moves it to ``path``
    (:mod:`fdo_pin.campaigns.results`).

    A write that fails (a full disk) stops the writing, never the sweep: a CSV file is cut back to
    its last whole row and kept, a torn Parquet file (unreadable) is removed, and :attr:`problem`
    says so in one line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.partial = partial_path(path)
        self.written = 0  # rows in the file (CSV: whole rows flushed; Parquet: rows handed over)
        self.problem: str | None = None
        self._pending: list[dict] = []
        self._handle = self._csv = self._parquet = None
        self._whole_bytes = 0  # CSV: the file up to its last whole row
        if path.suffix == ".csv":
            self._handle = create_new(self.partial, "x", newline="")
            self._csv = csv.DictWriter(self._handle, fieldnames=ROW_COLUMNS)
            self._guarded(self._csv.writeheader)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            self._schema = pa.schema([(name, pa.string() if name in ("controller", "status", "message", "worker")
                                       else pa.int64() if name == "seed" else pa.float64()) for name in ROW_COLUMNS])
            self._handle = create_new(self.partial, "xb")
            self._parquet = pq.ParquetWriter(self._handle, self._schema)

    def _guarded(self, write, flush: bool = True) -> bool:
        """Run ``write`` (and flush a CSV); on an OSError stop writing (:meth:`_fail`). True if it wrote."""
        if self.problem is not None:
            return False
        try:
            write()
            if self._csv is not None and flush:
                self._handle.flush()
                self._whole_bytes = self._handle.tell()
        except OSError as error:
            self._fail(error)
            return False
        return True

    def write(self, row: Mapping) -> None:
        """Append one row (CSV: flushed now; Parquet: with the next row group)."""
        if self._csv is not None:
            if self._guarded(lambda: self._csv.writerow({name: row[name] for name in ROW_COLUMNS})):
                self.written += 1
            return
        if self.problem is None:
            self._pending.append(row)
            self.written += 1
        if len(self._pending) >= PARQUET_ROW_GROUP:
            self._guarded(self._flush)

    def _flush(self) -> None:
        import pyarrow as pa

        if self._pending:
            self._parquet.write_table(pa.Table.from_pylist([{k: r[k] for k in ROW_COLUMNS} for r in self._pending],
                                                           schema=self._schema))
            self._pending = []

    def _close(self) -> None:
        if self._parquet is not None:
            self._flush()
            self._parquet.close()
            self._parquet = None
        self._handle.close()

    def _fail(self, error: OSError) -> None:
        """Stop writing after ``error``: keep a CSV's whole rows, remove a torn Parquet file."""
        for close in ([self._parquet.close] if self._parquet is not None else []) + [self._handle.close]:
            with contextlib.suppress(Exception):  # what is still buffered cannot be written either
                close()
        self._parquet = None
        reason = f"cannot be written ({error.strerror or error})"
        if self._csv is not None and self._whole_bytes:
            os.truncate(self.partial, self._whole_bytes)
            self.problem = f"{reason}; it keeps the first {self.written} rows, the summary covers every run"
        else:
            self.partial.unlink(missing_ok=True)
            self.written = 0
            self.problem = f"{reason}; the torn file was removed, the summary covers every run"

    def finish(self, complete: bool) -> Path | None:
        """Close the file; move it to :attr:`path` if ``complete`` (a sweep that ran every run). The
        path of the rows, or None when no file is left (:attr:`problem`). An
        :class:`~fdo_pin.errors.OutputError` when :attr:`path` appeared meanwhile (the rows stay
        at :attr:`partial`)."""
        if self.problem is None:
            self._guarded(self._close, flush=False)
        if self.problem is not None:
            return self.partial if self.partial.exists() else None
        if not complete:
            return self.partial
        publish(self.partial, self.path)
        return self.path

    def abandon(self) -> bool:
        """Close after a failure; remove the file when it holds no row (nothing half-written is
        left). True when it was removed."""
        with contextlib.suppress(Exception):
            self._close()
        if self.written:
            return False
        self.partial.unlink(missing_ok=True)
        return True


def sweep(client, families: Sequence[RunFamily], seeds: Sequence[int],
          writer: RowWriter | None = None) -> tuple[list[dict], str | None, float]:
    """Run every family on every seed: ``(rows, why it stopped early or None, wall time s)``
    (:func:`~fdo_pin.campaigns.cluster.run_rows`), each row also written to ``writer`` as it arrives."""
    rows: list[dict] = []
    started = time.perf_counter()

    def keep(_: int, row: dict) -> None:
        rows.append(row)
        if writer is not None:
            writer.write(row)

    tasks = [(family, seed) for family in families for seed in seeds]
    stopped = run_rows(client, tasks, keep, f"sweep {families[0].spec.robot.target}")
    return rows, stopped, time.perf_counter() - started


def summarize(rows: Sequence[Mapping], controllers: Sequence[str], tolerance: float) -> list[dict]:
    """Per controller: runs; ``held``, the runs that did not fail whose worst-joint max |e| after 1 s
    is within ``tolerance`` (rad); ``failed`` and the failures (seed order); ``missed``, the seeds of
    every run not held (failed ones included); and the statistics of each summary figure over the
    runs that did not fail."""
    out = []
    for name in controllers:
        mine = sorted((row for row in rows if row["controller"] == name), key=lambda row: row["seed"])
        good = [row for row in mine if row["status"] != FAILED]
        failures = [{"seed": row["seed"], "message": row["message"]} for row in mine if row["status"] == FAILED]
        held = [row for row in good if row["max_abs_error_after_1s"] <= tolerance]
        missed = sorted(set(row["seed"] for row in mine) - set(row["seed"] for row in held))
        out.append({"controller": name, "runs": len(mine), "held": len(held), "failed": len(failures),
                    "missed": missed, "failures": failures,
                    "figures": {column: statistics([row[column] for row in good]) for column, _, _ in SUMMARY_FIGURES}})
    return out


def sweep_document(robot: str, families: Sequence[RunFamily], seeds: Sequence[int], rows, stopped: str | None,
                   wall_time_s: float, workers: int, out: Path | None, scheduler: str | None,
                   tolerance: float) -> dict:
    """The ``sweep --json`` document (schema in docs/cli.md); ``stopped`` is why the sweep ended
    early (None: every run came back), ``out`` where the rows are (the partial name then)."""
    return {
        "robot": robot, "scenario": families[0].scenario, "plant": families[0].spec.plant,
        "runs": len(seeds), "first_seed": seeds[0], "scheduler": scheduler or "local",
        "workers": workers, "wall_time_s": wall_time_s,
        "runs_per_second": len(rows) / wall_time_s if wall_time_s > 0 else None,
        "completed": len(rows), "interrupted": stopped is not None, "stopped": stopped, "out": None if out is None else str(out),
        "tolerance_rad": tolerance,
        "controllers": summarize(rows, [family.spec.controller for family in families], tolerance),
    }


def missed_any(document: Mapping) -> bool:
    """Whether any run of the sweep ``document`` was not held (exit status 1)."""
    return any(entry["missed"] for entry in document["controllers"])


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}" if abs(value) >= 1e-3 or value == 0 else f"{value:.2e}"


def format_sweep(document: Mapping) -> str:
    """The readable summary: one block of columns per controller (median, p95, worst), then failures."""
    controllers = document["controllers"]
    first, count = document["first_seed"], document["runs"]
    seeds = f"seeds {first}..{first + count - 1}" if count else "no seeds"
    lines = [f"sweep {document['robot']}: {count} {document['scenario']} runs per controller ({seeds}), "
             f"{document['plant']} plant, {document['workers']} workers on {document['scheduler']}, "
             f"{document['wall_time_s']:.1f} s ({document['runs_per_second'] or 0:.1f} runs/s)"]
    if document["interrupted"]:
        lines.append(f"INCOMPLETE ({document['stopped']}): {document['completed']} of {count * len(controllers)} runs finished; the summary "
                     "covers those only")
    width = 12
    lines.append(f"{'':<38}" + "".join(f"{c['controller']:<{3 * width}}" for c in controllers))
    lines.append(f"{'figure':<38}" + "".join(f"{s:<{width}}" for _ in controllers for s in STATISTICS))
    for column, label, unit in SUMMARY_FIGURES:
        cells = "".join(f"{_cell(c['figures'][column][s]):<{width}}" for c in controllers for s in STATISTICS)
        lines.append(f"{label + (f' ({unit})' if unit != '-' else ''):<38}{cells}")
    lines.append(f"{'runs, held, failed':<38}" + "".join(f"{c['runs']}, {c['held']}, {c['failed']}".ljust(3 * width)
                                                           for c in controllers))
    tolerance = document["tolerance_rad"]
    for entry in controllers:
        missed = entry["missed"]
        if missed:
            listed = ", ".join(map(str, missed[:LISTED_FAILURES])) + (
                f", ... ({len(missed) - LISTED_FAILURES} more in --json)" if len(missed) > LISTED_FAILURES else "")
            lines.append(f"  MISSED {entry['controller']}: {len(missed)} of {entry['runs']} runs not held within "
                         f"{tolerance:.3g} rad (max |e| after 1 s) or failed: seeds {listed}")
        for failure in entry["failures"][:LISTED_FAILURES]:
            lines.append(f"  FAILED {entry['controller']} seed {failure['seed']}: {failure['message']}")
        if entry["failed"] > LISTED_FAILURES:
            lines.append(f"  ... and {entry['failed'] - LISTED_FAILURES} more (all in --json and --out)")
    if document["out"]:
        lines.append(f"rows: {document['out']}" + (" (incomplete: the sweep stopped early)"
                                                    if document["interrupted"] else ""))
    return "\n".join(lines)


def check_plot_folder(folder: Path) -> list[Path]:
    """The PNG paths of :func:`write_plots` in ``folder``, checked before any run (nothing is
    created): matplotlib (the ``plot`` extra) is there; ``folder`` is a folder that holds none of
    them and takes a new file, or can be created (its nearest existing ancestor is a folder that
    takes a new folder). It mirrors :func:`fdo_pin.runlog.figures._output_paths`, which creates the
    folder as it checks: a campaign refused later (a bad config) must not leave one behind."""
    from ..runlog.figures import _pyplot

    _pyplot(folder)
    paths = [folder / f"sweep_{column}.png" for column, _, _ in SUMMARY_FIGURES]
    problem = "cannot be used"
    try:
        ancestor = next((p for p in [folder, *folder.parents] if p.is_symlink() or p.exists()), Path.cwd())
        if not ancestor.is_dir():
            raise FdoPinError(folder, "is not a folder" if ancestor == folder
                              else f"cannot create the folder: {ancestor} is not a folder")
        if ancestor != folder:
            problem = "cannot create the folder"
            probe_folder(ancestor, make_folder=True)
            return paths
        held = [path.name for path in paths for name in (path, partial_path(path)) if taken(name)]
        if held:
            raise FdoPinError(folder, f"already holds {', '.join(held)}; choose another folder")
        problem = "cannot be written"
        probe_folder(folder)
    except OSError as error:
        raise FdoPinError(folder, f"{problem} ({error.strerror or error})") from None
    return paths


def write_plots(rows: Sequence[Mapping], controllers: Sequence[str], robot: str, folder: Path,
                complete: bool = True) -> tuple[list[Path], list[str]]:
    """One PNG per summary figure in ``folder`` (``sweep_<figure>.png``): the distribution of the figure
    over the runs that did not fail, one histogram per controller on log-spaced bins (the ``plot``
    extra). Each is drawn to its partial name and moved to its own when ``complete``
    (:mod:`fdo_pin.campaigns.results`): ``(paths written, one line per problem)``; a file that
    appeared meanwhile is never overwritten (the plot stays under its partial name)."""
    from ..runlog.figures import _pyplot

    pyplot = _pyplot(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(folder, f"cannot create the folder ({error.strerror or error})") from None
    written, problems = [], []
    for column, label, unit in SUMMARY_FIGURES:
        path = folder / f"sweep_{column}.png"
        figure, axis = pyplot.subplots(figsize=(7, 4))
        samples = {name: np.array([r[column] for r in rows if r["controller"] == name and r["status"] != FAILED])
                   for name in controllers}
        positive = np.concatenate([values[values > 0] for values in samples.values()])
        positive = positive if positive.size else np.ones(1)  # all zeros (never saturated): one bin at 1
        bins = np.geomspace(positive.min(), max(positive.max(), positive.min() * 10), 40)
        for name, values in samples.items():
            axis.hist(np.clip(values, bins[0], None), bins=bins, histtype="step", lw=1.5, label=f"{name} ({values.size})")
        axis.set_xscale("log")
        axis.set_xlabel(f"{label}" + (f" ({unit})" if unit != "-" else "") + ", log scale; zeros at the left edge")
        axis.set_ylabel("runs")
        axis.set_title(f"{robot}: {label} over {max(len(v) for v in samples.values())} random runs")
        axis.legend()
        axis.grid(True, alpha=0.3)
        figure.tight_layout()
        partial = partial_path(path)
        try:
            with create_new(partial, "xb") as handle:
                figure.savefig(handle, format="png", dpi=110)
        except OSError as error:  # a full disk
            partial.unlink(missing_ok=True)
            problems.append(f"{partial}: cannot be written ({error.strerror or error}); nothing was left")
            continue
        except FdoPinError as error:  # the partial name taken meanwhile: not ours, left alone
            problems.append(str(error))
            continue
        finally:
            pyplot.close(figure)
        try:
            if complete:
                publish(partial, path)
            written.append(path if complete else partial)
        except OutputError as error:  # the name taken meanwhile: the plot stays at its partial name
            problems.append(str(error))
            written.append(partial)
    return written, problems
