"""Read a run's MCAP back into times and signal arrays, also when the file was cut short.

The file is read front to back (no need for its summary section or footer): the metadata and
attachment records, then each chunk, decompressed and CRC-checked. A file that ends early (the
process was killed) or whose last chunk is damaged yields every complete chunk before that point,
with ``truncated`` set. The signals are exactly the float64 values the simulator produced.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from ..errors import FdoPinError
from .cdr_decode import decode_joint_states
from .schema import (
    JOINT_STATE_TOPICS,
    JOINT_STATES_TOPIC,
    RUN_METADATA,
    STATUS_METADATA,
    TRACKING_ERROR,
    decode_metadata,
    signal_topics,
)

TRUNCATED = "truncated"  # the status of a log that has no end record
COMPLETE = "complete"  # the status the simulator records for a run that reached its end


@dataclass(frozen=True)
class RunRecord:
    """One run as read from its log."""

    path: Path
    stamps_ns: np.ndarray  # (N,) int64 simulation time, ns
    signals: dict[str, np.ndarray]  # the run's recorded signals (RunInfo.signals) -> (N, n)
    run: dict[str, object]  # the RUN_METADATA record, decoded (see schema.run_metadata)
    status: str  # "complete", "stopped: ...", "incomplete: ..." or TRUNCATED
    truncated: bool  # the file ends before its footer (or in a damaged chunk)
    attachments: dict[str, bytes]  # name -> content (the URDF, the sidecar)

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
    complete: bool = False


def _scan(path: Path) -> _Contents:
    """Every record up to the footer, or up to where the file stops making sense."""
    contents = _Contents({}, {}, {}, {})
    try:
        stream = open(path, "rb")
    except OSError as error:
        raise FdoPinError(path, f"cannot read ({error.strerror or error})") from None
    with stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    for inner in breakup_chunk(record, validate_crc=True):
                        _keep(contents, inner)
                elif isinstance(record, Footer):
                    contents.complete = True
                else:
                    _keep(contents, record)
        except (McapError, ValueError, struct.error, zstandard.ZstdError) as error:
            # a short read, a chunk cut in the middle (zstd error) or damaged (CRC): the log ends here
            if not contents.metadata:
                raise FdoPinError(path, f"not a readable MCAP file ({error})") from None
    return contents


def _keep(contents: _Contents, record: object) -> None:
    if isinstance(record, Message):
        contents.messages.setdefault(record.channel_id, []).append(record.data)
    elif isinstance(record, Channel):
        contents.topics[record.id] = record.topic
    elif isinstance(record, Metadata):
        contents.metadata[record.name] = record.metadata
    elif isinstance(record, Attachment):
        contents.attachments[record.name] = record.data


def _messages(contents: _Contents, topic: str, path: Path) -> list[bytes]:
    ids = [channel for channel, name in contents.topics.items() if name == topic]
    if not ids or not contents.messages.get(ids[0]):
        raise FdoPinError(path, f"no {topic} messages: not an fdo-pin run log")
    return contents.messages[ids[0]]


def read_run_log(path: Path) -> RunRecord:
    """Read the run log at ``path`` (see the module docstring).

    Raises :class:`~fdo_pin.errors.FdoPinError` for a missing file, a file that is not an fdo-pin
    MCAP run log, or one cut short before its first complete chunk.
    """
    path = Path(path)
    if not path.is_file():
        raise FdoPinError(path, "no such file" if not path.exists() else "is not a file")
    contents = _scan(path)
    if RUN_METADATA not in contents.metadata:
        raise FdoPinError(path, f"no {RUN_METADATA} metadata: not an fdo-pin run log")
    if not any(contents.messages.get(channel) for channel, topic in contents.topics.items()
               if topic == JOINT_STATES_TOPIC):
        raise FdoPinError(path, "the log ends before its first complete chunk: no samples to read")
    run = decode_metadata(contents.metadata[RUN_METADATA])
    signals: dict[str, np.ndarray] = {}
    stamps: list[np.ndarray] = []
    for topic, names in JOINT_STATE_TOPICS.items():
        states = decode_joint_states(_messages(contents, topic, path), f"{path} {topic}")
        stamps.append(states.stamps_ns)
        for name, values in zip(names, (states.position, states.velocity, states.effort)):
            if name is not None:
                signals[name] = values
    for signal in signal_topics(run["diagnostics"]):
        if signal.signal != TRACKING_ERROR:  # derived: q − q_ref
            signals[signal.signal] = decode_joint_states(
                _messages(contents, signal.topic, path), f"{path} {signal.topic}").position
    counts = {values.shape[0] for values in signals.values()} | {s.size for s in stamps}
    if len(counts) != 1 or not all(np.array_equal(stamps[0], other) for other in stamps[1:]):
        raise FdoPinError(path, "the topics do not hold the same samples")
    status_record = contents.metadata.get(STATUS_METADATA)
    status = str(decode_metadata(status_record)["status"]) if status_record else TRUNCATED
    return RunRecord(
        path=path,
        stamps_ns=stamps[0],
        signals=signals,
        run=run,
        status=status,
        truncated=not contents.complete,
        attachments=contents.attachments,
    )
