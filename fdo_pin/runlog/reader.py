"""Read a run's MCAP back into times and signal arrays, also when the file was cut short.

The file is read front to back (no need for its summary section or footer): the metadata and
attachment records, then each chunk, decompressed and CRC-checked. A file that ends early (the
process was killed) yields every complete chunk before that point, with ``truncated`` set. A damaged
chunk (CRC, compression) is skipped and reading goes on after it; damaged framing (a length field)
is skipped to the next chunk record. Either way the samples lost are named as time spans
(:attr:`RunRecord.lost_spans_s`), and :attr:`RunRecord.notes` says in one line each what was lost, as
for a truncated file, so that every command that reads logs can say so. The metadata records'
checksums are verified (:mod:`fdo_pin.runlog.integrity`), and the run record's fields checked
(:func:`~fdo_pin.runlog.schema.check_run_metadata`) and against the samples (as many values per sample
as joints; sample k at k·dt, none past the duration, none missing but to damage), since a checksum
catches a flipped bit but not an edit sealed again, nor anything in a log written before the
checksums. The signals are exactly the float64 values the simulator produced.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from ..errors import FdoPinError
from ..files import open_regular_file
from .cdr_decode import decode_float64_arrays, decode_joint_states
from .integrity import verified_metadata
from .schema import (
    JOINT_STATE_TOPICS,
    JOINT_STATES_TOPIC,
    RUN_METADATA,
    STATUS_METADATA,
    TRACKING_ERROR,
    check_run_metadata,
    signal_topics,
)

TRUNCATED = "truncated"  # the status of a log that has no end record
COMPLETE = "complete"  # the status the simulator records for a run that reached its end
EARLIER_SIGNAL_PREFIX = "/controller/"  # where logs of an earlier layout put their signals (refused, in one line)


@dataclass(frozen=True)
class RunRecord:
    """One run as read from its log."""

    path: Path
    stamps_ns: np.ndarray  # (N,) int64 simulation time, ns (the log times less the run's start_time_ns)
    signals: dict[str, np.ndarray]  # the run's recorded signals (RunInfo.signals) -> (N, n)
    run: dict[str, object]  # the RUN_METADATA record, decoded (see schema.run_metadata)
    status: str  # "complete", "stopped: ...", "incomplete: ..." or TRUNCATED
    truncated: bool  # the file ends before its footer
    attachments: dict[str, bytes]  # name -> content (the URDF, the sidecar)
    lost_spans_s: tuple[tuple[float, float], ...] = ()  # (first, last) time (s) of samples lost to damage
    notes: tuple[str, ...] = ()  # one line each, naming the file: damage skipped, truncation, no checksums

    @property
    def t(self) -> np.ndarray:
        """(N,) simulation time, s."""
        return self.stamps_ns / 1e9

    @property
    def recovered_until_s(self) -> float:
        """Time of the last sample read (s)."""
        return float(self.stamps_ns[-1]) / 1e9


@dataclass
class _Contents:
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    topics: dict[int, str]
    messages: dict[int, list[bytes]]
    log_times: dict[int, list[int]]
    complete: bool = False
    damaged: int = 0  # damaged chunks or records skipped


# A zstd chunk record (MCAP spec): opcode, record length, message start and end times, uncompressed
# size, uncompressed CRC, then the compression string: reading resumes at the next one of these.
_CHUNK_MARK = struct.pack("<I", 4) + b"zstd"
_CHUNK_MARK_AT = 1 + 8 + 8 + 8 + 8 + 4
READ_ERRORS = (McapError, ValueError, struct.error, zstandard.ZstdError)


def _scan(path: Path) -> _Contents:
    """Every record up to the footer, skipping damaged chunks and records (see the module docstring)."""
    contents = _Contents({}, {}, {}, {}, {})
    with open_regular_file(path) as stream:
        size = stream.seek(0, 2)
        with (mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) if size else contextlib.nullcontext(b"")) as data:
            position = 0
            while position is not None:
                stopped, error = _read_records(stream, position, contents)
                if stopped is None:
                    break
                if not contents.metadata:
                    raise FdoPinError(path, f"not a readable MCAP file ({error})")
                position = _next_chunk(data, stopped + 1)
                contents.damaged += position is not None  # damaged framing: resume at the next chunk
    return contents


def _next_chunk(data: bytes | mmap.mmap, after: int) -> int | None:
    """Offset of the first chunk record that starts at or after ``after``, or ``None``."""
    mark = data.find(_CHUNK_MARK, after + _CHUNK_MARK_AT)
    while mark >= 0 and data[mark - _CHUNK_MARK_AT] != Opcode.CHUNK:
        mark = data.find(_CHUNK_MARK, mark + 1)
    return mark - _CHUNK_MARK_AT if mark >= 0 else None


def _read_records(stream: BinaryIO, start: int, contents: _Contents) -> tuple[int | None, Exception | None]:
    """Keep the records from byte ``start`` on; ``(None, None)`` at the footer or the end of the file,
    else ``(offset, error)``: the end of the last record read and why the next one could not be."""
    stream.seek(start)
    reader = StreamReader(stream, skip_magic=start > 0, emit_chunks=True)
    good = start
    try:
        for record in reader.records:
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except READ_ERRORS:
                    contents.damaged += 1
                    inner = []
                for item in inner:
                    _keep(contents, item)
            elif isinstance(record, Footer):
                contents.complete = True
            else:
                _keep(contents, record)
            good = stream.tell()
    except READ_ERRORS as error:
        return (None, None) if good == stream.seek(0, 2) else (good, error)
    return None, None


def _keep(contents: _Contents, record: object) -> None:
    if isinstance(record, Message):
        contents.messages.setdefault(record.channel_id, []).append(record.data)
        contents.log_times.setdefault(record.channel_id, []).append(record.log_time)
    elif isinstance(record, Channel):
        contents.topics[record.id] = record.topic
    elif isinstance(record, Metadata):
        contents.metadata[record.name] = record.metadata
    elif isinstance(record, Attachment):
        contents.attachments[record.name] = record.data


def _channel(contents: _Contents, topic: str, path: Path) -> int:
    ids = [channel for channel, name in contents.topics.items() if name == topic]
    if not ids or not contents.messages.get(ids[0]):
        if any(name.startswith(EARLIER_SIGNAL_PREFIX) for name in contents.topics.values()):
            raise FdoPinError(path, f"its signals are JointState topics under {EARLIER_SIGNAL_PREFIX}, a layout this "
                                    f"fdo-pin does not read (it reads {topic} and the like); run it again to log it")
        raise FdoPinError(path, f"no {topic} messages: not an fdo-pin run log")
    return ids[0]


def _messages(contents: _Contents, topic: str, path: Path) -> list[bytes]:
    return contents.messages[_channel(contents, topic, path)]


def _signal(contents: _Contents, topic: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A signal topic's (N,) log times (ns) and (N, n) values."""
    channel = _channel(contents, topic, path)
    return (np.array(contents.log_times[channel], dtype=np.int64),
            decode_float64_arrays(contents.messages[channel], f"{path} {topic}").values)


def read_run_log(path: Path) -> RunRecord:
    """Read the run log at ``path`` (see the module docstring).

    Raises :class:`~fdo_pin.errors.FdoPinError` for a missing file, a file that is not an fdo-pin
    MCAP run log, one cut short before its first complete chunk, or one whose metadata is corrupted
    (see the module docstring).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise FdoPinError(f"path {path!r:.60}", "is not a run log path")
    path = Path(path)
    contents = _scan(path)
    if RUN_METADATA not in contents.metadata:
        raise FdoPinError(path, f"no {RUN_METADATA} metadata: not an fdo-pin run log")
    run, sealed = verified_metadata(contents.metadata[RUN_METADATA], RUN_METADATA, path)
    check_run_metadata(run, path)
    if not any(contents.messages.get(channel) for channel, topic in contents.topics.items()
               if topic == JOINT_STATES_TOPIC):
        raise FdoPinError(path, "the log ends before its first complete chunk: no samples to read")
    signals: dict[str, np.ndarray] = {}
    stamps: list[np.ndarray] = []
    for topic, names in JOINT_STATE_TOPICS.items():
        states = decode_joint_states(_messages(contents, topic, path), f"{path} {topic}")
        stamps.append(states.stamps_ns)
        for name, values in zip(names, (states.position, states.velocity, states.effort)):
            if name is not None:
                signals[name] = values
    for signal in signal_topics(run["controller"], run["diagnostics"]):
        if signal.signal != TRACKING_ERROR:  # derived: q − q_ref
            log_times, signals[signal.signal] = _signal(contents, signal.topic, path)
            stamps.append(log_times)
    origin = run.get("start_time_ns", 0)  # a log written before fdo-pin stamped UTC times started at 0
    stamps = [s - origin for s in stamps]
    counts = {values.shape[0] for values in signals.values()} | {s.size for s in stamps}
    if len(counts) != 1 or not all(np.array_equal(stamps[0], other) for other in stamps[1:]):
        raise FdoPinError(path, "the topics do not hold the same samples")
    widths = sorted({values.shape[1] for values in signals.values()})
    if widths != [len(run["joints"])]:
        raise FdoPinError(path, f"the topics hold {' or '.join(map(str, widths))} value(s) per sample, but metadata "
                                f"{RUN_METADATA!r} names {len(run['joints'])} joint(s): the log is corrupted")
    status = TRUNCATED
    if STATUS_METADATA in contents.metadata:
        values, status_sealed = verified_metadata(contents.metadata[STATUS_METADATA], STATUS_METADATA, path)
        if not isinstance(values.get("status"), str) or not values["status"]:
            raise FdoPinError(path, f"metadata {STATUS_METADATA!r} has no status string (got "
                                    f"{values.get('status')!r:.60}): the log is corrupted")
        status, sealed = values["status"], sealed and status_sealed
    notes = [] if sealed else [f"{path}: its metadata has no checksums (a log written before fdo-pin sealed "
                               "them): the settings its figures use are not verified"]
    lost_spans = _checked_lost_spans(stamps[0], run, contents.damaged > 0, path)
    if contents.damaged:
        lost = ", ".join(f"t = {first:.3f} to {last:.3f} s" for first, last in lost_spans)
        notes.append(f"{path}: {contents.damaged} damaged chunk(s) or record(s) skipped; "
                     f"{'samples lost: ' + lost if lost else 'no sample lost'}; the rest is kept")
    if not contents.complete:
        notes.append(f"{path}: truncated log (no end record); what is read ends at t = {float(stamps[0][-1]) / 1e9:.3f} s")
    return RunRecord(
        path=path,
        stamps_ns=stamps[0],
        signals=signals,
        run=run,
        status=status,
        truncated=not contents.complete,
        attachments=contents.attachments,
        lost_spans_s=lost_spans,
        notes=tuple(notes),
    )


def _checked_lost_spans(stamps_ns: np.ndarray, run: dict[str, object], damaged: bool,
                        path: Path) -> tuple[tuple[float, float], ...]:
    """:func:`_lost_spans`, after checking that the samples are where the metadata's ``dt`` and
    ``duration`` put them: sample k at k·dt (to 1/1000 of dt), in order, none after the end, and
    none missing unless a damaged chunk was skipped."""
    dt, duration = float(run["dt"]), float(run["duration"])
    dt_ns = dt * 1e9
    index = np.rint(stamps_ns / dt_ns)
    on_grid = (not np.any(np.abs(stamps_ns - index * dt_ns) > 1e-3 * dt_ns + 1) and np.all(np.diff(index) >= 1)
               and 0 <= index[0] and index[-1] <= duration / dt + 1)
    spans = _lost_spans(stamps_ns, dt) if on_grid else ()
    if not on_grid or (spans and not damaged):
        raise FdoPinError(path, f"metadata {RUN_METADATA!r}: 'dt' ({dt:g} s) and 'duration' ({duration:g} s) do "
                                f"not match the samples' times ({_times(stamps_ns)}): the log is corrupted")
    return spans


def _times(stamps_ns: np.ndarray) -> str:
    """The samples' times in a few words (for a refusal)."""
    if stamps_ns.size == 1:
        return f"one sample, at t = {stamps_ns[0] / 1e9:g} s"
    return (f"{stamps_ns.size} samples from t = {stamps_ns[0] / 1e9:g} to {stamps_ns[-1] / 1e9:g} s, the first two "
            f"{(stamps_ns[1] - stamps_ns[0]) / 1e9:g} s apart")


def _lost_spans(stamps_ns: np.ndarray, dt: float) -> tuple[tuple[float, float], ...]:
    """``(first, last)`` times (s) of the samples missing between those read (sample k is at k·dt)."""
    index = np.rint(stamps_ns / (dt * 1e9)).astype(np.int64)
    gaps = np.flatnonzero(np.diff(np.concatenate([[-1], index])) > 1)
    return tuple((float((index[g - 1] + 1 if g else 0) * dt), float((index[g] - 1) * dt)) for g in gaps)
